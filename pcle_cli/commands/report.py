"""``pcle report``: recompute a run's task metrics from its run directory."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated, Any

import typer
from rich.table import Table
from rich.text import Text

from pcle_cli.commands._common import JsonOpt, console, format_value, print_json, styled

#: Display name, unit and direction of each task metric.
METRIC_LABELS: dict[str, tuple[str, str]] = {
    "mean_cr": ("mean CR", "higher is better"),
    "in_focus_pct": ("in focus [%]", "CR >= T2"),
    "motion_smoothness": ("motion smoothness [m/s^3]", "lower is smoother"),
    "task_time_s": ("task time [s]", ""),
    "mean_cpbd": ("mean CPBD", "higher is sharper (Narvekar)"),
    "mean_mbm": ("mean MBM [px]", "lower is sharper (Marziliano)"),
    "min_clearance_um": ("min clearance [um]", "truth"),
    "mean_clearance_um": ("mean clearance [um]", "truth"),
    "contacts": ("contacts", "clearance <= 0"),
    "contact_time_s": ("contact time [s]", ""),
    "peak_lateral_speed_mm_s": ("peak lateral speed [mm/s]", ""),
    "time_to_focus_s": ("time to focus [s]", "first CR >= T2"),
    "in_focus_area_mm2": ("in-focus area [mm^2]", "union of FOV discs at frames with CR >= T2"),
    "ms_lateral": ("MS of x-y alone [m/s^3]", "truth, analysis only"),
    "ms_axial": ("MS of z alone [m/s^3]", "truth, analysis only"),
    "clearance_p10_um": ("clearance, 10th percentile [um]", "after the first in-focus frame"),
    "clearance_p50_um": ("clearance, median [um]", "after the first in-focus frame"),
    "clearance_p90_um": ("clearance, 90th percentile [um]", "after the first in-focus frame"),
}


def metrics_table(metrics: dict[str, Any], title: str) -> Table:
    """A rich table of task metrics."""
    table = Table(title=Text(title))  # Text: never read as markup, on any console
    table.add_column("metric")
    table.add_column("value", justify="right")
    table.add_column("note", style="dim")
    for key, value in metrics.items():
        label, note = METRIC_LABELS.get(key, (key, ""))
        table.add_row(Text(label), format_value(value), Text(note))
    return table


def report(
    run_dir: Annotated[Path, typer.Argument(help="A run directory written by 'pcle run' (a damaged one is refused, naming the file and the line), or a ROS 1 bag (.bag).")],
    json_out: JsonOpt = False,
) -> None:
    """Recompute the task metrics of RUN_DIR from its recorded trajectory and frames (or of a bag from its topics)."""
    if run_dir.suffix == ".bag" and not run_dir.is_dir():
        print_bag_report(run_dir, json_out)
        return
    from pcle_cli.trial.runs import report_run

    out = report_run(run_dir)
    if json_out:
        print_json(out)
        return
    console.print(metrics_table(out["metrics"], title=f"{out['framework']} (seed {out['seed']}): {run_dir}"))
    console.print("matches summary.json" if out["matches_summary"] else styled("differs from summary.json", "red"))
    from pcle_cli.trial.task_metrics import contact_sentence

    console.print(contact_sentence(out["contact"]), style="bold red" if out["contact"]["events"] else None)
    console.print(metrics_table(out["diagnostics"], title="diagnostics: where MS comes from, the clearance band"))


def print_bag_report(path: Path, json_out: bool) -> None:
    """``pcle report BAG``: the metrics the bag's topics allow, and its topics."""
    from rich.table import Table

    from pcle_cli.ros.bag import report_bag

    out = report_bag(path)
    if json_out:
        print_json(out)
        return
    console.print(metrics_table(out["metrics"], title=f"{out['framework']} (bag): {path}"))
    table = Table(title="topics")
    for col in ("topic", "type", "messages"):
        table.add_column(col)
    for topic, info in sorted(out["topics"].items()):
        table.add_row(topic, info["type"], str(info["count"]))
    console.print(table)
    console.print(f"{out['frames']} frames, {out['poses']} SHER poses (every {out['pose_period_s'] * 1e3:.2f} ms), "
                  f"{out['rejected_messages']} messages rejected; '-' marks metrics the bag's topics do not allow")
