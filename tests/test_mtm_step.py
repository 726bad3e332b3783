"""The MTM's PyBullet client steps at ``teleop.mtm_step_hz`` (once per control period by default).

The arm's torques and the hand's force are set at control ticks and held; the world re-sends them
before every step of the arm's client. Stepping the client once per control period must then
integrate the same held commands as three physics ticks do, to the accuracy of a coarser step, and
never drop or double them (docs/decisions.md, "The MTM's client steps once per control period").
"""

from __future__ import annotations

import numpy as np
import pytest
from typer.testing import CliRunner

from pcle_cli.cli import app
from pcle_cli.errors import ConfigError
from pcle_cli.profile import load_profile
from pcle_cli.sim.world import World
from pcle_cli.trial.loop import Trial, TrialOptions


def _held_push(mtm_step_hz: int, seconds: float = 0.5) -> tuple[np.ndarray, int]:
    """Handle positions at each control tick under gravity compensation and a held hand push; steps of the arm's client."""
    prof = load_profile(overrides={"teleop.mtm_step_hz": mtm_step_hz})
    world = World(prof, seed=0, with_mtm=True)
    mtm, every = world.mtm, world._contact_every
    steps = 0
    original = mtm.mark_stepped

    def counted() -> None:
        nonlocal steps
        steps += 1
        original()

    mtm.mark_stepped = counted
    out = []
    try:
        for tick in range(int(seconds * prof.loop.physics_hz)):
            if tick % every == 0:  # a control tick: new commands, held until the next one
                out.append(mtm.tip_pose()[0].copy())
                mtm.apply_torque(mtm.gravity_torque())
                mtm.apply_hand_force([0.4 * np.sin(tick / 90.0), 0.3, -0.2])
            world.step()
    finally:
        world.close()
    return np.array(out), steps


def test_one_step_of_the_arm_per_control_period_integrates_the_held_commands() -> None:
    fine, fine_steps = _held_push(600)
    coarse, coarse_steps = _held_push(200)
    assert fine_steps == 300 and coarse_steps == 100  # 0.5 s: every tick, every control period
    travel = np.linalg.norm(fine - fine[0], axis=1)
    assert travel.max() > 0.02  # the push moves the handle by centimetres
    gap = np.linalg.norm(fine - coarse, axis=1)
    # A dropped re-send (torques only on one of three ticks) or a doubled one moves the arm by
    # millimetres here; a coarser step of the same held commands by a few percent of the travel.
    assert gap.max() < 0.03 * travel.max(), (gap.max(), travel.max())


@pytest.mark.parametrize("control_hz", [200, 100, 300])
def test_the_default_steps_the_arm_once_per_control_period(control_hz: int) -> None:
    prof = load_profile(overrides={"loop.control_hz": control_hz})
    assert prof.teleop.mtm_step_hz is None  # the control rate, whichever it is
    world = World(prof, seed=0, with_mtm=True)
    try:
        assert world._mtm_every == prof.loop.physics_hz // control_hz
    finally:
        world.close()


@pytest.mark.parametrize("hz", [150, 100, 1200])
def test_a_rate_that_does_not_fit_the_loop_is_refused(hz: int) -> None:
    with pytest.raises(ConfigError, match="teleop.mtm_step_hz"):
        load_profile(overrides={"teleop.mtm_step_hz": hz})
    res = CliRunner().invoke(app, ["run", "-f", "teleop", "--duration", "0.1", "--set", f"teleop.mtm_step_hz={hz}"])
    assert res.exit_code == 2
    assert "teleop.mtm_step_hz" in res.output and "Traceback" not in res.output


def test_a_closed_loop_trial_moves_the_handle_alike_at_both_rates() -> None:
    """1 s of hybrid teleop: the handle paths differ by far less than the hand leads the handle."""
    paths = []
    for hz in (600, 200):
        trial = Trial(load_profile(overrides={"teleop.mtm_step_hz": hz}), TrialOptions(framework="hybrid-teleop", seed=0))
        rows = []
        try:
            for _ in range(600):
                if trial.tick % 3 == 0:
                    rows.append(np.r_[trial.world.mtm.tip_pose()[0], trial.device.hand.x_hand_m])
                trial.step()
        finally:
            trial.close()
        paths.append(np.array(rows))
    fine, coarse = paths
    gap = np.linalg.norm(fine[:, :3] - coarse[:, :3], axis=1)
    lead = np.linalg.norm(fine[:, :3] - fine[:, 3:], axis=1)
    travel = np.linalg.norm(fine[:, :3] - fine[0, :3], axis=1)
    assert travel.max() > 5e-3
    assert gap.max() < 0.25 * np.median(lead), (gap.max(), np.median(lead))
    assert gap.max() < 0.01 * travel.max()
