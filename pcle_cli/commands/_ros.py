"""The ``--backend ros`` and ``--bag`` paths of ``pcle run`` (kept apart from the simulated path)."""

from __future__ import annotations

from pathlib import Path
from typing import Any

from pcle_cli.commands._common import Reporter
from pcle_cli.errors import PcleInputError
from pcle_cli.profile import Profile


def run_backend(backend: str, prof: Profile, framework: str, run_dir: Path, bag: Path | None, prior: Any,
                axial_variant: str, duration_s: float | None, start_clearance_um: float | None, path: Path | None,
                realtime: bool, input_kind: str, gui: bool, json_out: bool) -> dict[str, Any]:
    """Check the options, then run on ROS (or the simulation with a bag); the outcome ``pcle run`` prints."""
    if backend not in ("sim", "ros"):
        raise PcleInputError(f"--backend {backend!r}: choose sim or ros")
    if bag is not None and bag.exists():
        raise PcleInputError(f"--bag {bag}: exists; choose a new file name")
    if bag is not None and bag.suffix != ".bag":
        raise PcleInputError(f"--bag {bag}: give a file name ending in .bag")
    if input_kind != "scripted" or gui:
        raise PcleInputError("--bag and --backend ros run the scripted operator (ROS: the robots' own); drop --input/--gui")
    from pcle_cli.frameworks.registry import get_spec

    get_spec(framework)  # an unknown framework: one line before connecting
    if backend == "sim":
        from pcle_cli.ros.sim_bag import run_sim_with_bag

        assert bag is not None
        return _with_progress(framework, json_out, lambda cb: run_sim_with_bag(
            prof, framework, prof.seed, run_dir, bag, prior=prior, axial_variant=axial_variant, duration_s=duration_s,
            start_clearance_um=start_clearance_um, path_file=str(path) if path else None, realtime=realtime,
            on_progress=cb))
    if prof.safety.faults:
        raise PcleInputError("--inject (safety.faults) acts on pcle's simulation; with --backend ros give it to "
                             "'pcle sim-node --inject'")
    for flag, value in (("--start-clearance-um", start_clearance_um), ("--path", path)):
        if value is not None:
            raise PcleInputError(f"{flag} sets up the simulation; with --backend ros give it to 'pcle sim-node'")
    from pcle_cli.ros.env import import_rospy
    from pcle_cli.ros.run import RosRunOptions, run_ros
    from pcle_cli.trial.runs import prior_meta

    import_rospy()
    opts = RosRunOptions(framework=framework, duration_s=duration_s or prof.task.duration_s, prior=prior,
                         axial_variant=axial_variant, bag=bag, extra_meta=prior_meta(prior))
    return _with_progress(framework + " (ROS)", json_out, lambda cb: run_ros(prof, opts, run_dir, on_progress=cb))


def _with_progress(label: str, json_out: bool, work: Any) -> dict[str, Any]:
    """Run ``work(on_progress)`` under the shared labelled progress (a bar on a terminal, lines otherwise)."""
    with Reporter(label, json_out=json_out) as reporter:
        return work(reporter.path)
