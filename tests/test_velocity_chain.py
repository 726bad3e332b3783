"""The quiet tick's velocity chain (trial/velocity_chain.py): the same run as the four methods it stands for."""

from __future__ import annotations

import numpy as np
import pytest

import pcle_cli.trial.loop as loop_module
from pcle_cli.profile import load_profile
from pcle_cli.trial.loop import Trial, TrialOptions
from pcle_cli.trial.velocity_chain import velocity_chain

#: Faults that make ticks loud (causes pending, states other than ENABLED, QP failures), so that
#: both the chain and the methods run within one trial and hand over to each other.
FAULTS = {
    "hybrid-teleop": ("image-stall@0.6:0.4", "mtm-jump@1.1:0.1", "image-blank@1.5:0.2", "qp-fail@1.9:0.05"),
    "hybrid-cooperative": ("force-nan@0.6:0.05", "image-saturated@0.9:0.2", "joint-block@1.3:0.6", "qp-fail@2.0:0.05"),
}


def _records(framework: str, chain: bool, monkeypatch: pytest.MonkeyPatch) -> tuple[list, list, list, int]:
    calls = {"done": 0}

    def counted(*args):
        got = velocity_chain(*args)
        calls["done"] += got is not None
        return got

    monkeypatch.setattr(loop_module, "velocity_chain", counted if chain else (lambda *args: None))
    prof = load_profile("default", {"task.side_mm": 0.5, "safety.faults": list(FAULTS[framework])})
    trial = Trial(prof, TrialOptions(framework=framework, seed=3, duration_s=2.4, start_clearance_um=700.0))
    try:
        trial.run()
        return trial.recorder.traj, trial.recorder.frames, trial.recorder.events, calls["done"]
    finally:
        trial.close()


@pytest.mark.parametrize("framework", sorted(FAULTS))
def test_the_chain_gives_the_methods_run(framework: str, monkeypatch: pytest.MonkeyPatch) -> None:
    """With injected faults (loud ticks run the methods), every trajectory row, frame row and event is the same."""
    traj_a, frames_a, events_a, done = _records(framework, True, monkeypatch)
    traj_b, frames_b, events_b, _ = _records(framework, False, monkeypatch)
    assert len(traj_a) == len(traj_b) == 480
    assert 100 < done < len(traj_a)  # it ran on the quiet ticks, and the methods on the loud ones
    assert np.array_equal(np.asarray(traj_a), np.asarray(traj_b), equal_nan=True)
    assert np.array_equal(np.asarray(frames_a), np.asarray(frames_b), equal_nan=True)
    assert events_a == events_b
    assert any(e["kind"] == "safety_guard" for e in events_a)


def test_the_chain_stops_without_changing_anything_when_a_guard_acts() -> None:
    """An advance in 'explore' mode (the explore guard) and a pending cause: None, and no array moved."""
    trial = Trial(load_profile("default"), TrialOptions(framework="hybrid-cooperative", seed=1, duration_s=1.0))
    try:
        while trial.time_s < 0.3:
            trial.step()
        mon, qp, robot = trial.monitor, trial.qp, trial.world.robot
        obs = trial.observe()
        assert mon.pre_step(obs) is obs and mon._q_cmd is not None
        advance = np.zeros(6)
        # along the optical axis (towards the tissue) faster than the image guards allow, and sideways
        advance[:3] = 4.0 * mon.max_advance_m_s * obs.tip_R[:, 2] + 2e-4 * obs.tip_R[:, 0]
        before = (mon._q_cmd.copy(), robot._x.copy(), mon.responses, mon._qp_failures)
        assert velocity_chain(mon, qp, robot, obs, advance, "explore") is None
        mon._pending.add("frame-stale")
        assert velocity_chain(mon, qp, robot, obs, advance, "gradient") is None
        mon._pending.clear()
        after = (mon._q_cmd, robot._x, mon.responses, mon._qp_failures)
        assert np.array_equal(before[0], after[0]) and np.array_equal(before[1], after[1])
        assert before[2:] == after[2:]
        # quiet: the same twist and velocity as the methods
        got = velocity_chain(mon, qp, robot, obs, advance, "gradient")
        assert got is not None
        q_cmd, x = mon._q_cmd.copy(), robot._x.copy()
        mon._q_cmd[:] = before[0]
        xd = mon.command(obs, advance, "gradient")
        sol = qp.solve(robot.jacobian(), xd, obs.q)
        qd = mon.joint_velocity(obs, sol.qd, sol.found, sol.status)
        robot.set_joint_targets(mon.joint_target())
        assert np.array_equal(got[0], xd) and np.array_equal(got[1], qd)
        assert not np.allclose(xd, advance)  # the image guards' advance limit acted on the twist
        assert np.array_equal(q_cmd, mon._q_cmd) and np.array_equal(x, robot._x)
    finally:
        trial.close()
