"""End to end against a real rosmaster: ``pcle sim-node`` and ``pcle run --backend ros``.

One test runs the whole session, so that one simulator and one master serve every step
(pytest-xdist may spread a module's tests over workers). The steps overlap where they can,
so that the session stays under a minute on a loaded 2-core machine:

1. a rosmaster on a free loopback port, and ``pcle sim-node`` with the MTM DISABLED and two
   faults injected into its streams (the MTM stream stops for 0.15 s, the image stream for
   0.6 s); while it builds its world:
2. ``pcle run --backend ros`` refuses to start (exit 2, one line) when a required topic is
   silent, and when the MTM is not ENABLED and homed;
3. a CRTK client (as ``crtk_python_client``/``dvrk_python`` do: ``state_command`` enable and
   home, wait on ``operating_state``) enables and homes the simulated MTM;
4. ``pcle run --backend ros --framework hybrid-teleop`` for 10 s with the scripted operator on
   the simulated MTM, recording a bag, while the same client publishes malformed messages
   (a NaN MTM pose, images of the wrong encoding, size and length) once: focus reached and
   kept, the run directory complete, the malformed messages rejected with events, the
   monitor's watchdogs acting on message age, the bag read by Debian's ``rosbag`` and by
   ``rosbags`` with the expected topics and counts, and ``pcle report`` on the bag.

Every time checked is a message stamp on the simulator's clock (``/clock``), never the wall
clock, so a slow machine makes the session longer, not different.
"""

from __future__ import annotations

import csv
import json
import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np
import pytest

from ros_support import pcle, require_ros, rosmaster, start_pcle, stop, wait_for

pytestmark = pytest.mark.slow

#: Operator times of the faults injected into the simulator's streams.
MTM_STALL = (5.0, 0.15)
IMAGE_STALL = (7.5, 0.6)
#: Smaller frames (CPU), and the SHER pose stamped by the simulator: ``--lockstep`` needs message
#: stamps (an unstamped ``Transform``, the SHER's default, is stamped on receipt).
SETS = ["--set", "imaging.frame_px=256", "--set", "ros.sher_pose_type=geometry_msgs/TransformStamped"]
#: The malformed messages the client sends: (topic, reason in the run's event).
MALFORMED = (("/MTML/measured_cp", "not finite"), ("/MTML/measured_cp", "not finite"),
             ("/pcle/image_raw", "encoding 'rgb8'"), ("/pcle/image_raw", "; expected "),
             ("/pcle/image_raw", "does not match"))

CRTK_CLIENT = textwrap.dedent("""
    import math, os, sys, time
    from pcle_cli.ros.env import crtk_msgs, import_rospy
    rospy = import_rospy()
    crtk = crtk_msgs()
    from geometry_msgs.msg import PoseStamped, Vector3
    from sensor_msgs.msg import Image
    go = sys.argv[1]
    rospy.init_node("crtk_client", anonymous=True, disable_signals=True)
    state, cmds, first_image = {}, [0], {}
    rospy.Subscriber("/MTML/operating_state", crtk.OperatingState,
                     lambda m: state.update(state=m.state, homed=m.is_homed, busy=m.is_busy))
    rospy.Subscriber("/eyerobot2/desiredTipVelocities", Vector3, lambda m: cmds.__setitem__(0, cmds[0] + 1))
    pub = rospy.Publisher("/MTML/state_command", crtk.StringStamped, queue_size=2)
    bad_cp = rospy.Publisher("/MTML/measured_cp", PoseStamped, queue_size=8)
    image_sub = rospy.Subscriber("/pcle/image_raw", Image,
                                 lambda m: first_image or first_image.update(w=m.width, h=m.height))

    def wait(cond, what):
        t_end = time.monotonic() + 300
        while not cond():
            if time.monotonic() > t_end:
                sys.exit("timed out waiting for " + what)
            time.sleep(0.02)

    wait(lambda: pub.get_num_connections() > 0 and "state" in state, "the MTM")
    assert state["state"] == "DISABLED", state
    print("MTM DISABLED", flush=True)
    wait(lambda: os.path.exists(go), "the go-ahead")  # the test has seen pcle run refuse
    pub.publish(crtk.StringStamped(string="enable"))
    wait(lambda: state["state"] == "ENABLED", "ENABLED")
    pub.publish(crtk.StringStamped(string="home"))
    wait(lambda: state["homed"] and not state["busy"], "homed")
    print("MTM", state["state"], "homed", state["homed"], flush=True)
    wait(lambda: first_image, "a frame")  # the frame size and encoding the grabber sends
    image_sub.unregister()
    bad_img = rospy.Publisher("/pcle/image_raw", Image, queue_size=8)
    # once the run has commanded the SHER for 2 s (and subscribes to us): malformed messages
    wait(lambda: cmds[0] >= 400 and bad_cp.get_num_connections() > 0 and bad_img.get_num_connections() > 0,
         "the run")
    w, h = first_image["w"], first_image["h"]

    def image(encoding, w, h, step, n):
        m = Image(encoding=encoding, width=w, height=h, step=step, is_bigendian=0, data=bytes(n))
        m.header.stamp = rospy.Time.now()
        return m

    for _ in range(2):
        p = PoseStamped()
        p.header.stamp = rospy.Time.now()
        p.pose.position.x, p.pose.orientation.w = math.nan, 1.0
        bad_cp.publish(p)
        time.sleep(0.05)
    for m in (image("rgb8", w, h, 3 * w, 3 * w * h), image("mono16", w + 6, h, 2 * w + 12, (2 * w + 12) * h),
              image("mono16", w, h, 2 * w, 2 * w * h - 2)):
        bad_img.publish(m)
        time.sleep(0.05)
    time.sleep(1.0)
    print("malformed sent", flush=True)
""")


def _rows(path: Path) -> list[dict[str, float]]:
    with path.open() as fh:
        return [{k: float(v) for k, v in row.items()} for row in csv.DictReader(fh)]


def _events(path: Path) -> list[dict]:
    return [json.loads(line) for line in path.read_text().splitlines() if line.strip()]


def _one_line_refusal(proc: subprocess.Popen, log: Path, needles: tuple[str, ...]) -> str:
    assert proc.wait(timeout=600) == 2, log.read_text()
    lines = [ln for ln in log.read_text().splitlines() if ln.strip()]
    assert len(lines) == 1 and lines[0].startswith("error:"), lines
    for needle in needles:
        assert needle in lines[0], lines[0]
    return lines[0]


def test_sim_node_and_ros_run_end_to_end(tmp_path: Path) -> None:
    require_ros()
    run_dir, bag = tmp_path / "run", tmp_path / "run.bag"
    go = tmp_path / "go"
    with rosmaster(tmp_path) as env:
        sim_log = tmp_path / "sim.log"
        sim = start_pcle(["sim-node", "--disabled", "--lockstep", "--start-clearance-um", "1160",
                          "--inject", "mtm-stall@%g:%g" % MTM_STALL, "--inject", "image-stall@%g:%g" % IMAGE_STALL,
                          *SETS], env, sim_log)
        procs = [sim]
        try:
            # 2. while the simulator builds its world: two refusals, and the client starts
            silent = start_pcle(["run", "--backend", "ros", "-f", "hybrid-teleop", "--duration", "1",
                                 "--out", str(tmp_path / "silent"), *SETS, "--set", "ros.image_topic=/pcle/no_camera",
                                 "--set", "ros.topic_wait_s=3", "--set", "ros.node_name=pcle_silent"], env, tmp_path / "silent.log")
            disabled = start_pcle(["run", "--backend", "ros", "-f", "hybrid-teleop", "--duration", "1",
                                   "--out", str(tmp_path / "disabled"), *SETS, "--set", "ros.topic_wait_s=60",
                                   "--set", "ros.node_name=pcle_disabled"],
                                  env, tmp_path / "disabled.log")
            client_log = tmp_path / "client.log"
            with client_log.open("w") as fh:
                client = subprocess.Popen([sys.executable, "-c", CRTK_CLIENT, str(go)], env=env, stdout=fh,
                                          stderr=subprocess.STDOUT, start_new_session=True)
            procs += [silent, disabled, client]
            _one_line_refusal(silent, tmp_path / "silent.log", ("is silent", "pcle sim-node"))
            _one_line_refusal(disabled, tmp_path / "disabled.log", ("DISABLED", "not homed", "enable and home"))
            assert not (tmp_path / "silent").exists() and not (tmp_path / "disabled").exists()
            # 3. the client enables and homes the simulated MTM
            wait_for(client_log, "MTM DISABLED", client)
            go.touch()
            wait_for(client_log, "MTM ENABLED homed True", client)
            # 4. the run (the client sends its malformed messages meanwhile)
            done = subprocess.run(pcle("run", "--backend", "ros", "-f", "hybrid-teleop", "--duration", "10",
                                       "--out", str(run_dir), "--bag", str(bag), "--json", *SETS),
                                  env=env, capture_output=True, text=True, timeout=900)
            assert done.returncode == 0, done.stderr[-3000:]
            outcome = json.loads(done.stdout)
            assert client.wait(timeout=120) == 0, client_log.read_text()
            assert "malformed sent" in client_log.read_text()
            stop(sim)  # the bag is read without the simulator competing for the CPU
            with (tmp_path / "report.json").open("w") as fh:
                report = subprocess.Popen(pcle("report", str(bag), "--json"), env=env, stdout=fh,
                                          stderr=subprocess.PIPE, text=True)
            info = subprocess.run(["rosbag", "info", "--yaml", str(bag)], env=env, capture_output=True, text=True,
                                  timeout=300)
            _, report_err = report.communicate(timeout=600)
            assert report.returncode == 0, report_err
        finally:
            for proc in procs:
                stop(proc)
    _check_run(run_dir, outcome)
    _check_rejections(run_dir)
    _check_watchdogs(run_dir, bag)
    _check_bag(run_dir, bag, info, json.loads((tmp_path / "report.json").read_text()))


def _check_run(run_dir: Path, outcome: dict) -> None:
    for name in ("COMPLETE", "profile.yaml", "meta.json", "trajectory.csv", "frames.csv", "frames.npz", "events.jsonl",
                 "summary.json", "timing.json", "environment.json", "path3d.png", "cr.png", "clearance.png"):
        assert (run_dir / name).is_file(), name
    summary = json.loads((run_dir / "summary.json").read_text())
    assert summary["backend"] == "ros" and summary["framework"] == "hybrid-teleop"
    assert summary["sim_time_s"] == pytest.approx(10.0, abs=0.05)
    assert summary["metrics"] == outcome["metrics"]
    m = outcome["metrics"]
    assert m["time_to_focus_s"] is not None and m["time_to_focus_s"] < 3.0, m
    frames = _rows(run_dir / "frames.csv")
    t = np.array([f["t_s"] for f in frames])
    cr = np.array([f["cr"] for f in frames])
    kept = (t >= m["time_to_focus_s"]) & (t < IMAGE_STALL[0])
    in_focus = float(np.mean(cr[kept] >= 0.47))  # focus.thresholds.t2 (paper: CR >= 0.47 is in focus)
    assert in_focus >= 0.4, f"in focus {in_focus:.0%} of the frames after focus was reached"
    assert float(np.mean(cr[kept] >= 0.10)) >= 0.95, "focus lost (CR below t1) after it was reached"
    clearance = np.array([f["clearance_m"] for f in frames])[kept]
    assert np.all(clearance > 0), "contact"  # the simulator's truth topic, recorded alongside
    events = _events(run_dir / "events.jsonl")
    teleop = [e for e in events if e["kind"] == "teleop_state"]
    assert teleop[0]["to"] == "ALIGNING" and teleop[1]["to"] == "FOLLOWING"
    assert teleop[1]["orientation_error_deg"] <= 5.0


def _check_rejections(run_dir: Path) -> None:
    summary = json.loads((run_dir / "summary.json").read_text())
    assert summary["rejected_messages"] == {"/MTML/measured_cp": 2, "/pcle/image_raw": 3}
    rejected = [(e["topic"], e["reason"]) for e in _events(run_dir / "events.jsonl") if e["kind"] == "message_rejected"]
    assert len(rejected) == len(MALFORMED)
    for (topic, reason), (want_topic, want) in zip(rejected, MALFORMED, strict=True):
        assert topic == want_topic and want in reason, (topic, reason)
    frames = _rows(run_dir / "frames.csv")
    assert all(np.isfinite(f["cr"]) for f in frames)  # no rejected frame reached the loop
    traj = _rows(run_dir / "trajectory.csv")
    assert all(np.isfinite(r["xd_vx_m_s"]) and np.isfinite(r["xd_vy_m_s"]) for r in traj)


def _gap(times: np.ndarray, after_s: float, longer_s: float) -> tuple[float, float]:
    """``(last, next)`` message times around the first gap longer than ``longer_s`` after ``after_s``."""
    idx = np.flatnonzero((np.diff(times) > longer_s) & (times[:-1] > after_s))
    assert idx.size >= 1, "the injected stall is not in the stream"
    return float(times[idx[0]]), float(times[idx[0] + 1])


def _check_watchdogs(run_dir: Path, bag: Path) -> None:
    from rosbags.rosbag1 import Reader

    from pcle_cli.ros.bag import typestore

    prof_safety = {"frame_stale_s": 2 / 60, "frame_timeout_s": 0.2, "stream_timeout_s": 0.03}  # profile defaults
    events = _events(run_dir / "events.jsonl")
    traj = _rows(run_dir / "trajectory.csv")
    t_tick = np.array([r["t_s"] for r in traj])
    axis = np.array([[r["axis_x"], r["axis_y"], r["axis_z"]] for r in traj])
    v = np.array([[r["xd_vx_m_s"], r["xd_vy_m_s"], r["xd_vz_m_s"]] for r in traj])
    v_axial = np.einsum("ij,ij->i", axis, v)
    v_lateral = np.linalg.norm(v - axis * v_axial[:, None], axis=1)

    def guard_on(name: str, t_s: float) -> bool:
        return any(e["kind"] == "safety_guard" and name in e["on"] and e["t_s"] == pytest.approx(t_s, abs=1e-9)
                   for e in events)

    # image stall: the first tick at which the last frame is older than two frame periods stops
    # the axial motion; the first one past frame_timeout_s retracts, then HOLD (zero command)
    t_frames = np.array([f["t_s"] for f in _rows(run_dir / "frames.csv")])
    last_frame, resumed = _gap(t_frames, 6.0, 0.3)
    assert IMAGE_STALL[1] <= resumed - last_frame <= IMAGE_STALL[1] + 0.1  # + frames the run did not take
    stale_tick = t_tick[np.argmax(t_tick - last_frame > prof_safety["frame_stale_s"] + 1e-9)]
    assert guard_on("frame-stale", stale_tick), (last_frame, stale_tick)
    states = [(e["t_s"], e["to"]) for e in events if e["kind"] == "safety_state" and last_frame < e["t_s"] < resumed]
    assert [s[1] for s in states[:2]] == ["RETRACT", "HOLD"], states
    timeout_tick = t_tick[np.argmax(t_tick - last_frame > prof_safety["frame_timeout_s"] + 1e-9)]
    assert states[0][0] == pytest.approx(timeout_tick, abs=1e-9)
    before_retract = (t_tick >= stale_tick) & (t_tick < timeout_tick)
    assert before_retract.sum() >= 10 and np.all(np.abs(v_axial[before_retract]) < 1e-12)
    in_hold = (t_tick >= states[1][0]) & (t_tick < resumed)
    assert in_hold.any() and np.all(np.abs(v[in_hold]) < 1e-12)
    # MTM stall: from the first tick at which the last MTM pose is 30 ms old the lateral command is zero
    store = typestore()
    with Reader(bag) as reader:
        meta = [store.deserialize_ros1(raw, c.msgtype).data for c, _, raw in reader.messages(
            connections=[c for c in reader.connections if c.topic == "/pcle/meta"])]
        t0 = json.loads(meta[0])["t0_ns"]
        stamps = []
        for c, _, raw in reader.messages(connections=[c for c in reader.connections if c.topic == "/MTML/measured_cp"]):
            msg = store.deserialize_ros1(raw, c.msgtype)
            if np.isfinite(msg.pose.position.x):  # the client's malformed poses are not MTM samples
                stamps.append(msg.header.stamp.sec * 10**9 + msg.header.stamp.nanosec)
    t_mtm = (np.sort(np.array(stamps)) - t0) * 1e-9
    last_mtm, resumed_mtm = _gap(t_mtm, 1.0, 0.1)
    assert resumed_mtm - last_mtm == pytest.approx(MTM_STALL[1], abs=0.02)
    mtm_stale_tick = t_tick[np.argmax(t_tick - last_mtm >= prof_safety["stream_timeout_s"] - 1e-9)]
    assert mtm_stale_tick - last_mtm < prof_safety["stream_timeout_s"] + 0.02  # ticks kept coming
    assert guard_on("mtm-stale", mtm_stale_tick), (last_mtm, mtm_stale_tick)
    stalled = (t_tick >= mtm_stale_tick) & (t_tick < resumed_mtm)
    assert stalled.sum() >= 10 and np.all(v_lateral[stalled] < 1e-12), v_lateral[stalled][:5]
    moving = (t_tick > 1.0) & (t_tick < last_mtm) & (v_lateral > 1e-6)
    assert moving.any(), "the operator never moved laterally: the stall check would prove nothing"


def _check_bag(run_dir: Path, bag: Path, info: subprocess.CompletedProcess, rep: dict) -> None:
    import yaml

    from pcle_cli.ros.bag import bag_contents

    assert info.returncode == 0, info.stderr
    debian = {t["topic"]: (t["type"], t["messages"]) for t in yaml.safe_load(info.stdout)["topics"]}
    ours = {k: (v["type"], v["count"]) for k, v in bag_contents(bag).items()}
    assert debian == ours
    for topic in ("/eye_robot/FrameEE", "/pcle/image_raw", "/MTML/measured_cp", "/MTML/measured_cv",
                  "/MTML/operating_state", "/footpedals/clutch", "/MTML/body/servo_cf",
                  "/eyerobot2/desiredTipVelocities", "/eyerobot2/desiredTipVelocitiesAngular",
                  "/MTML/use_gravity_compensation", "/MTML/lock_orientation", "/pcle_sim/clearance",
                  "/pcle/profile", "/pcle/meta"):
        assert topic in ours, topic
    timing = json.loads((run_dir / "timing.json").read_text())
    # every tick sends one twist, the safe stop three more
    assert ours["/eyerobot2/desiredTipVelocities"] == ("geometry_msgs/Vector3", timing["ticks"] + 3)
    assert ours["/eyerobot2/desiredTipVelocitiesAngular"][1] == timing["ticks"] + 3
    assert ours["/MTML/measured_cp"][0] == "geometry_msgs/PoseStamped"
    assert ours["/eye_robot/FrameEE"][0] == "geometry_msgs/TransformStamped"
    assert ours["/pcle/meta"][1] == 2 and ours["/pcle/profile"][1] == 1
    # 60 Hz frames over 10 s less the 0.6 s stall, and the client's 3 malformed ones
    n_frames = len(_rows(run_dir / "frames.csv"))
    valid = ours["/pcle/image_raw"][1] - 3
    assert n_frames - 1 <= valid <= 60 * (10.0 - IMAGE_STALL[1]) + 3  # the first frame came before the bag
    assert valid >= 0.8 * 60 * (10.0 - IMAGE_STALL[1])
    run_m = json.loads((run_dir / "summary.json").read_text())["metrics"]
    assert rep["frames"] == valid and rep["rejected_messages"] == 3
    assert rep["metrics"]["in_focus_pct"] == pytest.approx(run_m["in_focus_pct"], abs=3.0)
    assert rep["metrics"]["time_to_focus_s"] == pytest.approx(run_m["time_to_focus_s"], abs=0.05)
    assert rep["metrics"]["min_clearance_um"] == pytest.approx(run_m["min_clearance_um"], abs=5.0)
