"""The ROS options of ``pcle run`` and ``pcle sim-node`` through the CLI: refusals and the bag of a simulated run.

Most refusals need no ROS graph (they come before any connection); the dVRK 2.1 topic test runs
a real rosmaster on a free loopback port. The bag of ``pcle run --bag`` on the simulated backend
is read back by ``rosbags`` and, where ROS is installed, by Debian's ``rosbag info``.
"""

from __future__ import annotations

import json
import shutil
import subprocess
import sys
from pathlib import Path

import pytest
from cli_support import one_error_line

from ros_support import free_port

pytest.importorskip("rosbags")

SHORT = ["--duration", "0.5", "--set", "imaging.frame_px=256"]



def test_without_ros_backend_ros_says_what_to_install(cli, tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setitem(sys.modules, "rospy", None)  # import rospy -> ImportError, as without ROS
    monkeypatch.setattr("pcle_cli.ros.env.SYSTEM_ROS_DIRS", ())
    for args in (("run", "--backend", "ros", "-f", "hybrid-teleop", "--out", str(tmp_path / "r")),
                 ("sim-node", "--duration", "1")):
        line = one_error_line(cli(*args))
        assert "needs ROS 1" in line and "apt-get install ros-core python3-rospy" in line and "noetic" in line
    assert not (tmp_path / "r").exists()


@pytest.mark.parametrize(("args", "needle"), [
    (("--backend", "ros2"), "--backend 'ros2': choose sim or ros"),
    (("--bag", "{tmp}/run.txt"), "ending in .bag"),
    (("--bag", "{tmp}/exists.bag"), "exists; choose a new file name"),
    (("--backend", "ros", "--start-clearance-um", "900"), "give it to 'pcle sim-node'"),
    (("--backend", "ros", "--inject", "image-stall@2"), "pcle sim-node --inject"),
    (("--backend", "ros", "--input", "keyboard"), "drop --input/--gui"),
    (("--backend", "ros", "-f", "nope"), "nope"),
])
def test_bad_ros_options_exit_2_withone_error_line(cli, tmp_path: Path, args: tuple[str, ...], needle: str) -> None:
    (tmp_path / "exists.bag").write_bytes(b"")
    line = one_error_line(cli("run", "--out", str(tmp_path / "r"), *(a.format(tmp=tmp_path) for a in args)))
    assert needle in line, line
    assert not (tmp_path / "r").exists()


def test_no_master_isone_error_line(cli, tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    from ros_support import require_ros

    require_ros()
    monkeypatch.setenv("ROS_MASTER_URI", f"http://127.0.0.1:{free_port()}")
    for args in (("run", "--backend", "ros", "-f", "teleop", "--out", str(tmp_path / "r")), ("sim-node",)):
        assert "no ROS master answers" in one_error_line(cli(*args))


def test_bag_of_a_simulated_run_is_read_by_rosbags_and_rosbag(cli, tmp_path: Path) -> None:
    from pcle_cli.ros.bag import bag_contents

    bag = tmp_path / "run.bag"
    res = cli("run", "-f", "hybrid-teleop", "--seed", "0", "--out", str(tmp_path / "a"), "--bag", str(bag), "--json",
              *SHORT)
    assert res.exit_code == 0, res.output
    outcome = json.loads(res.stdout)
    assert outcome["bag"] == str(bag) and not list(tmp_path.glob(".tmp-*"))
    topics = bag_contents(bag)
    ticks = len((tmp_path / "a" / "trajectory.csv").read_text().splitlines()) - 1
    frames = len((tmp_path / "a" / "frames.csv").read_text().splitlines()) - 1
    assert ticks == 100 and frames == 30  # 0.5 s at 200 Hz control, 60 Hz imaging
    from pcle_cli.profile import load_profile

    # a frame is published when it arrives: the last imaging.latency_s of frames are still in flight
    in_flight = round(load_profile("default").imaging.latency_s * 60)
    expect = {"/eye_robot/FrameEE": ("geometry_msgs/Transform", ticks),
              "/eyerobot2/desiredTipVelocities": ("geometry_msgs/Vector3", ticks),
              "/MTML/measured_cp": ("geometry_msgs/PoseStamped", ticks),
              "/MTML/measured_cv": ("geometry_msgs/TwistStamped", ticks),
              "/pcle_sim/clearance": ("sensor_msgs/Range", ticks),
              "/pcle/image_raw": ("sensor_msgs/Image", frames - in_flight),
              "/pcle/profile": ("std_msgs/String", 1), "/pcle/meta": ("std_msgs/String", 2)}
    for topic, (msgtype, count) in expect.items():
        assert (topics[topic]["type"], topics[topic]["count"]) == (msgtype, count), topic
    # the run directory is the one of the same run without a bag
    plain = cli("run", "-f", "hybrid-teleop", "--seed", "0", "--out", str(tmp_path / "b"), "--json", *SHORT)
    assert plain.exit_code == 0, plain.output
    for name in ("trajectory.csv", "frames.csv", "events.jsonl"):
        assert (tmp_path / "a" / name).read_bytes() == (tmp_path / "b" / name).read_bytes(), name
    # the same seed gives the same bag, byte for byte
    again = tmp_path / "again.bag"
    assert cli("run", "-f", "hybrid-teleop", "--seed", "0", "--out", str(tmp_path / "c"), "--bag", str(again),
               "--json", *SHORT).exit_code == 0
    assert again.read_bytes() == bag.read_bytes()
    rep = cli("report", str(bag), "--json")
    assert rep.exit_code == 0, rep.output
    out = json.loads(rep.stdout)
    summary = json.loads((tmp_path / "a" / "summary.json").read_text())
    assert out["frames"] == frames - in_flight and out["poses"] == ticks and out["rejected_messages"] == 0
    assert out["metrics"]["mean_cr"] == pytest.approx(summary["metrics"]["mean_cr"], abs=1e-3)
    if shutil.which("rosbag"):
        info = subprocess.run(["rosbag", "info", "--yaml", str(bag)], capture_output=True, text=True, timeout=120)
        assert info.returncode == 0, info.stderr
        import yaml

        debian = {t["topic"]: (t["type"], t["messages"]) for t in yaml.safe_load(info.stdout)["topics"]}
        assert debian == {k: (v["type"], v["count"]) for k, v in topics.items()}


def test_report_of_a_file_that_is_not_a_bag_isone_error_line(cli, tmp_path: Path) -> None:
    bad = tmp_path / "bad.bag"
    bad.write_bytes(b"#ROSBAG V2.0\nnot really")
    assert "not a readable ROS 1 bag" in one_error_line(cli("report", str(bad)))
    assert "not found" in one_error_line(cli("report", str(tmp_path / "missing.bag")))


PUBLISHER_21 = """
import time
from pcle_cli.ros.env import import_rospy
rospy = import_rospy()
from geometry_msgs.msg import TransformStamped
from sensor_msgs.msg import Joy
rospy.init_node("dvrk21", anonymous=True, disable_signals=True)
cp = rospy.Publisher("/MTML/measured_cp", TransformStamped, queue_size=2)
clutch = rospy.Publisher("/footpedals/clutch", Joy, queue_size=2, latch=True)
clutch.publish(Joy(buttons=[0]))
print("advertised", flush=True)
while True:
    m = TransformStamped()
    m.header.stamp = rospy.Time.now()
    m.transform.rotation.w = 1.0
    cp.publish(m)
    time.sleep(0.02)
"""


def test_dvrk_21_topics_need_the_21_preset(tmp_path: Path) -> None:
    """A dVRK 2.1 console (TransformStamped measured_cp, /footpedals/) on a real master: the
    2.2 preset is refused naming the fix; the 2.1 preset passes the type check (and then waits for
    the SHER, which is silent here)."""
    from ros_support import pcle, require_ros, rosmaster, stop, wait_for

    require_ros()
    with rosmaster(tmp_path) as env:
        pub_log = tmp_path / "pub.log"
        with pub_log.open("w") as fh:
            pub = subprocess.Popen([sys.executable, "-c", PUBLISHER_21], env=env, stdout=fh, stderr=subprocess.STDOUT,
                                   start_new_session=True)
        try:
            wait_for(pub_log, "advertised", pub)
            base = ["run", "--backend", "ros", "-f", "hybrid-teleop", "--out", str(tmp_path / "r"),
                    "--set", "ros.topic_wait_s=1"]
            wrong = subprocess.run(pcle(*base), env=env, capture_output=True, text=True, timeout=300)
            right = subprocess.run(pcle(*base, "--set", "ros.preset=dvrk-2.1"), env=env, capture_output=True,
                                   text=True, timeout=300)
        finally:
            stop(pub)
    for res in (wrong, right):
        lines = res.stderr.splitlines()  # strict: no blank line may stand on stderr either
        assert res.returncode == 2 and len(lines) == 1 and lines[0].startswith("error:"), res.stderr
    assert "/MTML/measured_cp is published as geometry_msgs/TransformStamped" in wrong.stderr
    assert "--set ros.preset=dvrk-2.1" in wrong.stderr
    assert "published as" not in right.stderr and "/eye_robot/FrameEE" in right.stderr and "is silent" in right.stderr
    assert not (tmp_path / "r").exists()
