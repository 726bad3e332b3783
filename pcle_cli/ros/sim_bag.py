"""``pcle run --bag`` on the simulated backend: a simulated trial recorded as a ROS 1 bag.

The trial runs exactly as ``pcle run`` (same loop, same run directory, same bytes); its
streams are also written, with ``rosbags`` (no ROS needed), on the topics and in the units of
the real robots (:mod:`pcle_cli.profile.ros`), stamped with the trial's time from a fixed
epoch, so the bag of a seed is the same file every time. A bag of a simulated run and one of
``pcle run --backend ros`` against ``pcle sim-node`` can be compared with ``pcle report``.
"""

from __future__ import annotations

import json
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from pcle_cli.profile import Profile, profile_yaml
from pcle_cli.ros import messages as rm
from pcle_cli.ros.bag import META_TOPIC, PROFILE_TOPIC, BagWriter
from pcle_cli.trial.loop import Trial, TrialOptions, write_run
from pcle_cli.trial.recorder import TRAJ_COLUMNS
from pcle_cli.trial.runs import prior_meta, run_outcome

#: Stamps of a simulated bag: the trial's time after this epoch (2023-11-14, an arbitrary fixed instant).
BAG_EPOCH_NS = 1_700_000_000 * 10**9


class BaggedTrial(Trial):
    """A :class:`~pcle_cli.trial.loop.Trial` that also writes its streams into a bag."""

    def __init__(self, profile: Profile, options: TrialOptions, bag: BagWriter) -> None:
        super().__init__(profile, options)
        self.bag = bag
        self._clutch: bool | None = None
        ros = profile.ros
        self._topics = {k: ros.topic(k) for k in ("image", "sher_pose", "mtm_measured_cp", "mtm_measured_cv", "clutch",
                                                  "force", "truth", "sher_velocity", "task_done")}
        t = self._ns()
        bag.write_text(PROFILE_TOPIC, t, profile_yaml(profile))
        self._meta(None)

    def _ns(self) -> int:
        return BAG_EPOCH_NS + self.tick * 1_000_000_000 // self.rates.physics_hz

    def _meta(self, sim_time_s: float | None) -> None:
        self.bag.write_text(META_TOPIC, self._ns(), json.dumps({
            "framework": self.spec.name, "seed": self.options.seed, "backend": "sim", "t0_ns": BAG_EPOCH_NS,
            "sim_time_s": sim_time_s}))

    def _deliver_frames(self) -> None:
        # A frame is published when it arrives (after ``imaging.latency_s``), as a grabber does,
        # stamped with the time its exposure began.
        before = self.frame_index
        super()._deliver_frames()
        if self.frame_index != before and self.frame is not None:
            stamp_ns = BAG_EPOCH_NS + round(self.frame_t_s * 1e9)
            self.bag.write(self._topics["image"], "sensor_msgs/Image", self._ns(), rm.image(self.frame, stamp_ns))

    def _control_tick(self) -> None:
        super()._control_tick()
        t, ros, topics, bag = self._ns(), self.profile.ros, self._topics, self.bag
        p, R = self.world.robot.tip_pose()
        bag.write(topics["sher_pose"], ros.sher_pose_type, t, rm.pose(ros.sher_pose_type, p, R, t, scale=1e3))
        if self.mtm_p is not None and self.world.mtm is not None:
            _, r_mtm, twist = self.world.mtm.tip_state()
            bag.write(topics["mtm_measured_cp"], ros.mtm_measured_cp_type, t,
                      rm.pose(ros.mtm_measured_cp_type, self.mtm_p, r_mtm, int(BAG_EPOCH_NS + self.mtm_t_s * 1e9)))
            bag.write(topics["mtm_measured_cv"], "geometry_msgs/TwistStamped", t, rm.twist_stamped(twist[:3], twist[3:], t))
        if self.framework.lateral == "teleop" and self.device.pedal != self._clutch:
            self._clutch = bool(self.device.pedal)
            bag.write(topics["clutch"], "sensor_msgs/Joy", t, rm.joy(self._clutch, t), latching=True)
        if self.framework.lateral == "admittance":
            bag.write(topics["force"], "geometry_msgs/WrenchStamped", t,
                      rm.wrench_stamped(self.wrench, int(BAG_EPOCH_NS + self.wrench_t_s * 1e9)))
        bag.write(topics["truth"], "sensor_msgs/Range", t, rm.clearance_range(self.world.clearance_m(), t))
        k = TRAJ_COLUMNS.index("xd_vx_m_s")
        xd = self.recorder.traj[-1][k:k + 3]
        bag.write(topics["sher_velocity"], "geometry_msgs/Vector3", t, rm.vector3(np.asarray(xd) * 1e3))

    def finish(self) -> Path:
        """Close the bag (with the run's length in its metadata)."""
        self._meta(self.time_s)
        return self.bag.close()


def run_sim_with_bag(profile: Profile, framework: str, seed: int, run_dir: Path, bag_path: Path, *,
                     prior: Any | None = None, axial_variant: str = "combined", duration_s: float | None = None,
                     start_clearance_um: float | None = None, path_file: str | None = None, realtime: bool = False,
                     on_progress: Callable[[float, float], None] | None = None) -> dict[str, Any]:
    """:func:`pcle_cli.trial.runs.run_one` with a bag of the run's streams beside the run directory."""
    opts = TrialOptions(framework=framework, seed=seed, prior=prior, axial_variant=axial_variant,
                        duration_s=duration_s, start_clearance_um=start_clearance_um, path_file=path_file,
                        realtime=realtime, extra_meta=prior_meta(prior))
    bag = BagWriter(bag_path)
    ok = False
    try:
        trial = BaggedTrial(profile, opts, bag)
        try:
            result = trial.run(on_progress=on_progress)
            out_dir = write_run(trial, result, Path(run_dir))
            bag_out = trial.finish()
            ok = True
        finally:
            trial.close()
    finally:
        if not ok:
            bag.abort()
    outcome = run_outcome(trial, result, out_dir)
    outcome["bag"] = str(bag_out)
    return outcome
