"""The ``rospy`` plumbing shared by ``pcle run --backend ros`` and ``pcle sim-node``.

:class:`RosNode` registers one node with the master (checked to answer first, so a missing
``roscore`` is one line, not a hang), keeps the latest *valid* sample of every subscribed
topic with its stamp (:class:`Stream`), queues an event for every rejected message (a
:class:`~pcle_cli.ros.convert.Rejected` from the converter), and optionally writes every
message it receives or sends into a bag (:class:`~pcle_cli.ros.bag.BagWriter`).

Callbacks run on ``rospy``'s receive threads; the main loop reads :class:`Stream` samples
under their lock and drains the events, so the recorder is written from one thread.
"""

from __future__ import annotations

import importlib
import io
import logging
import os
import queue
import socket
import threading
import time
import xmlrpc.client
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

from pcle_cli.errors import PcleInputError
from pcle_cli.ros.convert import Rejected, has_header, header_stamp_ns
from pcle_cli.ros.env import crtk_msgs, import_rospy


class RosStartError(PcleInputError):
    """The ROS graph is not ready for a run (no master, a silent topic, a disabled MTM)."""


def msg_class(msgtype: str) -> type:
    """The Python class of ``pkg/Name`` (``crtk_msgs`` from pcle's generated copy when needed)."""
    pkg, _, name = msgtype.replace("/msg/", "/").partition("/")
    import_rospy()  # puts the system's ROS packages on the path when needed
    mod = crtk_msgs() if pkg == "crtk_msgs" else importlib.import_module(f"{pkg}.msg")
    return getattr(mod, name)


def serialize(msg: Any) -> bytes:
    """The ROS 1 wire bytes of a genpy message."""
    buf = io.BytesIO()
    msg.serialize(buf)
    return buf.getvalue()


def master_uri() -> str:
    """``$ROS_MASTER_URI`` or ROS's default."""
    return os.environ.get("ROS_MASTER_URI", "http://localhost:11311")


def check_master(timeout_s: float = 2.0) -> None:
    """Raise :class:`RosStartError` unless a ROS master answers at :func:`master_uri`."""
    uri = master_uri()
    old = socket.getdefaulttimeout()
    socket.setdefaulttimeout(timeout_s)
    try:
        code, _, _ = xmlrpc.client.ServerProxy(uri).getPid("/pcle_probe")
        if code != 1:
            raise OSError("bad answer")
    except (OSError, xmlrpc.client.Error):
        raise RosStartError(f"no ROS master answers at {uri}; start 'roscore' or set ROS_MASTER_URI") from None
    finally:
        socket.setdefaulttimeout(old)


def check_name_free(name: str, timeout_s: float = 2.0) -> None:
    """Raise :class:`RosStartError` if a node called ``/name`` is registered (the master would shut one down)."""
    uri = master_uri()
    old = socket.getdefaulttimeout()
    socket.setdefaulttimeout(timeout_s)
    try:
        code, _, node_uri = xmlrpc.client.ServerProxy(uri).lookupNode("/pcle_probe", "/" + name.lstrip("/"))
    except (OSError, xmlrpc.client.Error):
        return  # check_master reports an absent master
    finally:
        socket.setdefaulttimeout(old)
    if code == 1 and _node_answers(str(node_uri), timeout_s):
        raise RosStartError(f"a node /{name.lstrip('/')} is already running on {uri}; stop it, or give this one "
                            "another name with --set ros.node_name=NAME")


def _node_answers(node_uri: str, timeout_s: float) -> bool:
    """Whether the node's XML-RPC server answers (a crashed node stays registered until replaced)."""
    old = socket.getdefaulttimeout()
    socket.setdefaulttimeout(timeout_s)
    try:
        return xmlrpc.client.ServerProxy(node_uri).getPid("/pcle_probe")[0] == 1
    except (OSError, xmlrpc.client.Error):
        return False
    finally:
        socket.setdefaulttimeout(old)


@dataclass
class Sample:
    """One accepted message: its converted value, stamp and receive time (ROS time, ns)."""

    value: Any
    stamp_ns: int
    recv_ns: int
    seq: int

    def age_base_s(self, t0_ns: int) -> float:
        """The stamp as loop time: seconds after ``t0_ns``."""
        return (self.stamp_ns - t0_ns) * 1e-9


class Stream:
    """The latest valid sample of one topic."""

    def __init__(self, topic: str, msgtype: str) -> None:
        self.topic = topic
        self.msgtype = msgtype
        self.lock = threading.Lock()
        self.latest: Sample | None = None
        self.count = 0
        self.rejected = 0

    def get(self) -> Sample | None:
        """The latest accepted sample (``None`` before the first)."""
        with self.lock:
            return self.latest

    def offer(self, msg: Any, convert: Callable[[Any], Any], recv_ns: int) -> tuple[str, dict[str, Any]] | None:
        """Convert and keep ``msg``, or reject it: then the previous sample stays and an event is returned.

        The stamp is the header stamp for stamped types, the receive time otherwise.
        """
        try:
            stamp = header_stamp_ns(msg) if has_header(self.msgtype) else recv_ns
            value = convert(msg)
        except Rejected as exc:
            with self.lock:
                self.rejected += 1
                n = self.rejected
            if n <= 20 or n % 100 == 0:  # every reason early on, then a count
                return "message_rejected", {"topic": self.topic, "reason": str(exc), "rejected": n}
            return None
        with self.lock:
            self.count += 1
            self.latest = Sample(value, stamp, recv_ns, self.count)
        return None


class RosNode:
    """One ROS node: subscriptions that keep their latest valid sample, publishers, a bag.

    Parameters
    ----------
    name
        Node name (anonymous suffix off: one pcle node of each kind per graph).
    bag
        Write every received and sent message into this bag.
    """

    def __init__(self, name: str, bag: Any | None = None) -> None:
        check_master()
        check_name_free(name)
        self.rospy = import_rospy()
        self.rospy.init_node(name, anonymous=False, disable_signals=True)
        # rospy's own warnings (a peer connecting while we unregister, ...) go to the ROS log
        # file; the terminal keeps pcle's one-line errors and tables
        for logger in ("rospy", "rosout"):
            logging.getLogger(logger).setLevel(logging.ERROR)
        self.bag = bag
        self.streams: dict[str, Stream] = {}
        self.events: queue.SimpleQueue[tuple[int, str, dict[str, Any]]] = queue.SimpleQueue()
        self._subs: list[Any] = []
        self._pubs: dict[str, tuple[Any, str]] = {}
        self._wake: dict[str, threading.Condition] = {}
        #: The latest message of every subscribed topic (type, message), for a bag attached later.
        self._latest: dict[str, tuple[str, Any]] = {}

    def attach_bag(self, bag: Any) -> None:
        """Record into ``bag`` from now on, starting with the latest message of every subscribed topic.

        A latched topic (the clutch pedal's state, the MTM's operating state) may have sent its
        only message before recording starts; the bag then holds that state, stamped now.
        """
        t_ns = self.now_ns()
        for topic, (msgtype, msg) in sorted(dict(self._latest).items()):  # a copy: callbacks run meanwhile
            bag.write_raw(topic, msgtype, t_ns, serialize(msg))
        self.bag = bag

    # ------------------------------------------------------------------ time

    def now_s(self) -> float:
        """ROS time now [s]."""
        return self.rospy.get_rostime().to_sec()

    def now_ns(self) -> int:
        """ROS time now [ns]."""
        return int(self.rospy.get_rostime().to_nsec())

    def stamp(self, t_ns: int) -> Any:
        """A ROS time of ``t_ns`` nanoseconds."""
        return self.rospy.Time(int(t_ns) // 1_000_000_000, int(t_ns) % 1_000_000_000)

    # ------------------------------------------------------------------ subscribing

    def subscribe(self, key: str, topic: str, msgtype: str, convert: Callable[[Any], Any] | None,
                  on_message: Callable[[Any], None] | None = None) -> Stream:
        """Keep the latest sample of ``topic`` under ``key``; ``convert`` raises :class:`Rejected` to refuse one.

        The stamp is the header stamp for stamped types, the receive time otherwise.
        ``on_message(msg)`` sees every message before conversion (e.g. commands to act on);
        ``convert=None`` keeps no sample.
        """
        stream = Stream(topic, msgtype)
        self.streams[key] = stream
        cond = self._wake.setdefault(key, threading.Condition())

        def _cb(msg: Any) -> None:
            recv = self.now_ns()
            self._latest[topic] = (msgtype, msg)
            bag = self.bag
            if bag is not None:
                bag.write_raw(topic, msgtype, recv, serialize(msg))
            if on_message is not None:
                on_message(msg)
            if convert is None:
                return
            event = stream.offer(msg, convert, recv)
            if event is not None:
                self.events.put((recv, *event))
                return
            with cond:
                cond.notify_all()

        self._subs.append(self.rospy.Subscriber(topic, msg_class(msgtype), _cb, queue_size=4, tcp_nodelay=True))
        return stream

    def wait_new(self, key: str, after_seq: int, timeout_s: float) -> Sample | None:
        """Block until ``streams[key]`` has a sample newer than ``after_seq`` (``None`` on timeout)."""
        stream, cond = self.streams[key], self._wake[key]
        deadline = time.monotonic() + timeout_s
        with cond:
            while True:
                s = stream.get()
                if s is not None and s.seq > after_seq:
                    return s
                left = deadline - time.monotonic()
                if left <= 0:
                    return None
                cond.wait(left)

    def drain_events(self) -> list[tuple[int, str, dict[str, Any]]]:
        """Events queued by the callbacks since the last call (receive time, ROS ns)."""
        out = []
        while True:
            try:
                out.append(self.events.get_nowait())
            except queue.Empty:
                return out

    def published_types(self) -> dict[str, str]:
        """``{topic: type}`` of what the master knows is published."""
        try:
            return dict(self.rospy.get_published_topics())
        except Exception:  # noqa: BLE001 - the master went away: nothing is published
            return {}

    # ------------------------------------------------------------------ publishing

    def publisher(self, topic: str, msgtype: str, latch: bool = False) -> None:
        """Advertise ``topic``."""
        pub = self.rospy.Publisher(topic, msg_class(msgtype), queue_size=4, latch=latch, tcp_nodelay=True)
        self._pubs[topic] = (pub, msgtype)

    def publish(self, topic: str, msg: Any) -> None:
        """Send ``msg`` on an advertised topic (and record it in the bag)."""
        pub, msgtype = self._pubs[topic]
        if self.bag is not None:
            self.bag.write_raw(topic, msgtype, self.now_ns(), serialize(msg), latching=bool(pub.impl.is_latch))
        pub.publish(msg)

    def shutdown(self, reason: str = "done") -> None:
        """Unregister everything and stop the node."""
        for s in self._subs:
            s.unregister()
        for pub, _ in self._pubs.values():
            pub.unregister()
        self.rospy.signal_shutdown(reason)
