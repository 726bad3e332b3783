"""Interactive runs: a person drives a framework from the keyboard and watches the probe view.

:func:`run_interactive` is what ``pcle run --input keyboard`` and ``pcle run --gui`` call. It
builds the trial with a :class:`~pcle_cli.interactive.keyboard.KeyboardOperator` in place of
the simulated operator (``TrialOptions.operator_factory``), paces it against the wall clock
(``TrialOptions.realtime``), shows the live dashboard (terminal) or the PyBullet GUI, and
writes the run directory as a scripted run does, with ``input`` in its metadata.
"""

from __future__ import annotations

import sys
import time
from collections.abc import Callable
from pathlib import Path
from typing import IO, Any

from pcle_cli.errors import PcleInputError
from pcle_cli.profile import InteractiveConfig, Profile

INPUT_KINDS: tuple[str, ...] = ("scripted", "keyboard")


def keys_help(cfg: InteractiveConfig | None = None) -> str:
    """One-line key summary for ``pcle run --help``."""
    from pcle_cli.interactive.keyboard import legend

    rows = legend(cfg or InteractiveConfig(), lateral_kind="any")
    return "; ".join(f"{k} {v}" for k, v in rows)


def require_tty(stream: IO[Any] | None = None) -> None:
    """Raise :class:`PcleInputError` (exit 2, one line) unless ``stream`` (stdin) is a terminal."""
    s = sys.stdin if stream is None else stream
    try:
        ok = s.isatty()
    except (AttributeError, ValueError):
        ok = False
    if not ok:
        raise PcleInputError("--input keyboard needs a terminal, but stdin is not a TTY; "
                             "run it in an interactive terminal (or add --gui on a desktop), or use --input scripted")


def _safety_state(trial: Any) -> str:
    """The safety monitor's state as text (``trial.monitor.state``), or ``—`` without a monitor."""
    monitor = getattr(trial, "monitor", None)
    state = getattr(monitor, "state", None)
    if state is None:
        return "—"
    return str(getattr(state, "name", state))


def _status(trial: Any) -> dict[str, Any]:
    from pcle_cli.interactive.dashboard import contact_status

    cmd = getattr(trial, "last_cmd", None)
    return {"axial_mode": getattr(cmd, "axial_mode", "—") if cmd is not None else "—",
            "safety": _safety_state(trial), "contact": contact_status(getattr(trial, "world", None))}


def run_interactive(profile: Profile, framework: str, seed: int, run_dir: Path, *, input_kind: str = "keyboard",
                    gui: bool = False, prior: Any | None = None, axial_variant: str = "combined",
                    duration_s: float | None = None, start_clearance_um: float | None = None,
                    path_file: str | None = None, console: Any = None,
                    key_source: Callable[[], list[str]] | None = None) -> dict[str, Any]:
    """Run one real-time trial driven by the keyboard (or watched in the GUI); write its run directory.

    Parameters
    ----------
    input_kind
        ``keyboard`` (a person) or ``scripted`` (the simulated operator; with ``gui`` only).
    gui
        Open PyBullet's GUI (keys read there); needs a display.
    console
        The rich console of the terminal dashboard (stdout by default).
    key_source
        Replaces the terminal/GUI key reader (tests).

    Returns
    -------
    dict
        The run summary (as ``pcle_cli.trial.runs.run_one``), plus ``input`` and ``quit``.
    """
    from pcle_cli.interactive.keyboard import KeyboardOperator, RawTerminal, install_clutch
    from pcle_cli.trial.loop import Trial, TrialOptions, write_run
    from pcle_cli.trial.runs import prior_meta, run_outcome

    if input_kind not in INPUT_KINDS:
        raise PcleInputError(f"--input {input_kind!r}: choose {' or '.join(INPUT_KINDS)}")
    if input_kind == "scripted" and not gui:
        raise PcleInputError("run_interactive: --input scripted is interactive only with --gui")
    cfg = profile.interactive
    gui_view = None
    if gui:
        from pcle_cli.interactive.gui import require_display

        require_display()
    elif key_source is None:
        require_tty()

    holder: dict[str, Any] = {}

    def _factory(prof: Profile, path: Any, rng: Any) -> Any:
        source = key_source or (lambda: holder["keys"]())
        held = (lambda: holder["held"]()) if gui and key_source is None else None
        op = KeyboardOperator(cfg, source, held_source=held, path=path, tolerance_m=prof.task.done_tolerance_mm * 1e-3)
        holder["operator"] = op
        return op

    meta: dict[str, Any] = {"input": input_kind, "gui": gui, **prior_meta(prior)}
    opts = TrialOptions(framework=framework, seed=seed, prior=prior, axial_variant=axial_variant,
                        duration_s=duration_s, start_clearance_um=start_clearance_um, path_file=path_file,
                        realtime=True, extra_meta=meta, gui=gui,
                        operator_factory=_factory if input_kind == "keyboard" else None)
    from pcle_cli.trial.warmup import warm_kernels

    warm_kernels(profile, framework, prior=prior, axial_variant=axial_variant)  # no compile inside the real-time loop
    # Keys typed while the world is being built are not lost: cbreak mode starts before it.
    terminal = RawTerminal() if (input_kind == "keyboard" and not gui and key_source is None) else None
    if terminal is not None:
        terminal.__enter__()
        holder["keys"] = terminal.read_keys
    try:
        trial = Trial(profile, opts)
        try:
            lateral, axial = trial.framework.lateral, trial.framework.axial
            operator = holder.get("operator")
            if operator is not None:
                install_clutch(trial.device)
            if gui:
                from pcle_cli.interactive.gui import GuiView

                gui_view = GuiView(trial.world.client, cfg, trial.spec.name, lateral, axial,
                                   profile.focus.thresholds.t1, profile.focus.thresholds.t2,
                                   mosaic=_live_mosaic(profile))
                holder["keys"], holder["held"] = gui_view.read_keys, gui_view.held_keys
                result = _run_gui(trial, gui_view, operator)
            else:
                result = _run_terminal(trial, operator, cfg, lateral, axial, console)
            quit_ = bool(getattr(operator, "quit", False))
            if quit_:
                trial.recorder.event(trial.time_s, "operator_quit", input=input_kind,
                                     key_presses=int(getattr(operator, "presses", 0)))
            out_dir = write_run(trial, result, Path(run_dir))
        finally:
            if gui_view is not None:
                gui_view.close()
            trial.close()
    finally:
        if terminal is not None:
            terminal.restore()
    return {**run_outcome(trial, result, out_dir), "quit": quit_, "input": input_kind}


def _live_mosaic(prof: Profile) -> Any:
    """The live mosaic panel's builder for a profile's frames (issue 19)."""
    from pcle_cli.interactive.live_mosaic import LiveMosaic
    from pcle_cli.trial.run_frames import frame_px_um

    th = prof.focus.thresholds
    return LiveMosaic(frame_px_um(prof.imaging), th.t1, th.t2)


def _run_terminal(trial: Any, operator: Any, cfg: InteractiveConfig, lateral: str, axial: str, console: Any) -> Any:
    """The trial under the rich Live dashboard (alternate screen), refreshed by rich's own thread."""
    from rich.console import Console
    from rich.live import Live

    from pcle_cli.interactive.dashboard import Dashboard
    from pcle_cli.interactive.keyboard import legend

    con = console if console is not None else Console(highlight=False)
    prof = trial.profile
    dash = Dashboard(trial.spec.name, lateral, axial, prof.focus.thresholds.t1, prof.focus.thresholds.t2,
                     trial.path, trial.world.pole_xy_m(),
                     (legend(cfg, lateral, axial), legend(cfg, lateral, axial, compact=True)),
                     status=lambda: _status(trial), focus_brightness=operator.focus_brightness,
                     frame_max_px=cfg.frame_max_px, progress=trial.progress_fraction, mosaic=_live_mosaic(prof))
    operator.observers.append(dash.observe)
    with Live(dash, console=con, screen=True, auto_refresh=True, refresh_per_second=cfg.dashboard_hz,
              redirect_stdout=False, redirect_stderr=False, transient=True):
        try:
            return trial.run()
        except KeyboardInterrupt:
            # Ctrl-C: stop like q, and still write the run directory.
            operator.quit = True
            from pcle_cli.trial.loop import TrialResult

            return TrialResult(trial.metrics(), trial.done, trial.time_s, time.perf_counter() - dash.wall0_s, 0)


def _run_gui(trial: Any, view: Any, operator: Any) -> Any:
    """The trial with the PyBullet GUI: the frame panel is refreshed from the loop's progress hook."""

    def _tick(*_: Any) -> None:
        view.show(trial, operator)

    if operator is not None:
        operator.observers.append(_tick)
    return trial.run(on_progress=_tick)
