"""``pcle register``: the registration scan and the prior model (paper §II)."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer
from rich.table import Table

from pcle_cli.atomic import check_output_file
from pcle_cli.commands._common import (JsonOpt, ProfileOpt, SetOpt, console, finite, long_work, print_json,
                                       resolve_profile)
from pcle_cli.errors import PcleInputError
from pcle_cli.plots import check_plot_path
from pcle_cli.profile import parse_set_option

MODEL_SUFFIXES = (".yaml", ".yml", ".json")
#: The longest scan ``pcle register`` runs unless ``--duration`` or ``--set task.duration_s`` says
#: otherwise [s] (assumption: a registration is one lap, not a timed trial, so the trials' 180 s
#: cap does not bound it; the default profile's lap takes 210 s for seed 0, and the study's ten
#: unfinished laps had covered 65-99 % in 180 s, i.e. laps of up to about 280 s: 600 s leaves twice
#: that). The study's scans keep ``task.duration_s``, the protocol's cap.
REGISTER_DURATION_S = 600.0


def register(
    profile: ProfileOpt = "default",
    region: Annotated[str, typer.Option("--region", help="'triangle' (the 3 mm task triangle) or a waypoints file (x_mm, y_mm from the pole).")] = "triangle",
    samples: Annotated[int | None, typer.Option("--samples", help="In-focus positions sampled for the fit.", min=6)] = None,
    out: Annotated[Path, typer.Option("--out", help="Prior model file to write (.yaml or .json); replaced if it exists.")] = Path("prior.yaml"),
    plot: Annotated[Path | None, typer.Option("--plot", help="Write the model figure (surface, scan path, samples) to this file (png, pdf, svg, ...).")] = None,
    framework: Annotated[str, typer.Option("--framework", "-f", help="Hybrid framework that does the scan.")] = "hybrid-teleop",
    seed: Annotated[int | None, typer.Option("--seed", help="Random seed; default from the profile.")] = None,
    duration: Annotated[float | None, typer.Option("--duration", help="Longest scan in simulated seconds (>= 0.01); the lap usually closes sooner. Default: 600, or task.duration_s when --set gives it.", parser=finite(0.01))] = None,
    sets: SetOpt = None,
    json_out: JsonOpt = False,
) -> None:
    """Scan the region's perimeter once with the image optimizer, fit the quadric prior model and save it.

    The in-focus positions (CR >= T2) of the scan are sampled over the perimeter and fitted
    with z = a x^2 + b y^2 + c xy + d x + e y + f. The registration time is reported (the
    paper counts it in the hybrid frameworks' task time).
    """
    from pcle_cli.frameworks.registry import get_spec
    from pcle_cli.trial.registration_scan import plot_registration, registration_summary, run_registration

    check_output_file(out, option="--out", suffixes=MODEL_SUFFIXES, what="prior model file")
    if plot is not None:
        check_plot_path(plot, option="--plot")
        if plot.resolve() == out.resolve():
            raise PcleInputError(f"--plot {str(plot)!r} is the --out file; give the figure another name")
    region_file = None if region == "triangle" else region
    if region_file is not None and not Path(region_file).is_file():
        raise PcleInputError(f"--region {region!r}: not 'triangle' and no such file")
    spec = get_spec(framework)
    if spec.axial != "autofocus":
        raise PcleInputError(f"--framework {framework!r}: registration needs a hybrid framework (hybrid-teleop or hybrid-cooperative)")
    if duration is None and "task.duration_s" not in parse_set_option(sets or []):
        duration = REGISTER_DURATION_S
    prof = resolve_profile(profile, sets, seed=seed, **{"task.duration_s": duration})
    with long_work("registration scan", json_out=json_out) as progress:
        outcome = run_registration(prof, prof.seed, out, framework=framework, region_file=region_file,
                                   n_samples=samples, on_progress=progress.path)
    plot_path = plot_registration(outcome, plot) if plot is not None else None
    summary = registration_summary(outcome, plot_path)
    if json_out:
        print_json(summary)
        return
    table = Table(title="prior model (registration)")
    table.add_column("quantity")
    table.add_column("value", justify="right")
    for k, v in summary.items():
        table.add_row(k, str(v))
    console.print(table)
