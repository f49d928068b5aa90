"""Third-party UR clients against `teleop emulate-ur` (run by ci/ur-clients).

Checks that ur_rtde's RTDEReceiveInterface (its default recipe and an explicit one) and
urx (secondary-interface joint data and the real-time monitor) read the emulator's joint
positions and velocities while the arm moves under a streamed speedj. The truth is the
known commanded motion: joint speeds reach the commanded values and positions advance by
their integral, and both clients agree with each other and with the emulator's log.
"""
import math
import os
import socket
import sys
import time

mode = sys.argv[1]
# ur_rtde's Python binding and urx both use the standard ports.
P = lambda p: p
QD = [0.2, -0.1, 0.15, 0.0, 0.3, -0.25]
failures = []


def check(cond, what):
    print(("ok   " if cond else "FAIL ") + what, flush=True)
    if not cond:
        failures.append(what)


def stream_speedj(sock, seconds, period=0.05):
    """Streams speedj(QD, a=4, t=0.1) in the background, as the controller's own client
    does; returns the thread (join it to wait for the end of the stream)."""
    import threading

    def body():
        end = time.time() + seconds
        line = "speedj([%s], 4.0, 0.1)\n" % ",".join("%.6f" % v for v in QD)
        while time.time() < end:
            sock.sendall(line.encode())
            time.sleep(period)

    th = threading.Thread(target=body, daemon=True)
    th.start()
    return th


def close(a, b, tol):
    return all(abs(x - y) <= tol for x, y in zip(a, b))


if mode == "rtde":
    import rtde_receive

    # Default recipe (ur_rtde asks for every variable it knows for this version).
    r = rtde_receive.RTDEReceiveInterface("127.0.0.1")
    # Explicit recipe.
    r2 = rtde_receive.RTDEReceiveInterface("127.0.0.1", -1.0, ["timestamp", "actual_q", "actual_qd", "robot_mode", "safety_mode"])
    check(r.isConnected() and r2.isConnected(), "ur_rtde connects (default and explicit recipe)")
    q0 = r.getActualQ()
    check(close(q0, [0.0, -1.57, 1.57, -1.57, -1.57, 0.0], 1e-9), "initial actual_q = the emulator's q0: %s" % q0)
    check(r.getRobotMode() == 7 and r.getSafetyMode() == 1, "robot_mode RUNNING (7), safety_mode NORMAL (1)")
    s = socket.create_connection(("127.0.0.1", P(30002)))
    t0 = r.getTimestamp()
    th = stream_speedj(s, 1.0)
    th.join(0.8)
    qd, qd2 = r.getActualQd(), r2.getActualQd()
    q, t1 = r.getActualQ(), r.getTimestamp()
    q2, t2 = r2.getActualQ(), r2.getTimestamp()
    check(close(qd, QD, 1e-3), "default recipe: actual_qd = commanded %s ~ %s" % (QD, [round(v, 4) for v in qd]))
    check(close(qd2, QD, 1e-3), "explicit recipe: actual_qd = commanded (%s)" % [round(v, 4) for v in qd2])
    # Displacement: integral of a lagged, accel-limited ramp; bounded by QD·T and QD·(T − ramp − lag).
    th.join()
    T = t1 - t0
    ok = all(abs(q[i] - q0[i]) <= abs(QD[i]) * T + 1e-6 and abs(q[i] - q0[i]) >= abs(QD[i]) * (T - 0.2) - 1e-6 for i in range(6))
    check(ok and T > 0.7, "actual_q advanced by the integral of the commanded speed over %.3f s" % T)
    # Each interface keeps the last packet its own thread received, so the two samples can
    # be some packets apart on a loaded machine: while moving they agree to the commanded
    # speed times their timestamps' difference (plus 10 ms, for a packet arriving between
    # a getter and its timestamp), at rest exactly.
    dt = abs(t1 - t2) + 0.01
    moving = all(abs(q[i] - q2[i]) <= abs(QD[i]) * dt + 1e-6 for i in range(6))
    check(moving, "both recipes agree on actual_q while moving (samples %.3f s apart)" % abs(t1 - t2))
    s.sendall(b"stopj(4.0)\n")
    time.sleep(0.3)
    check(close(r.getActualQd(), [0] * 6, 1e-9), "stopj brings actual_qd to zero")
    check(close(r.getActualQ(), r2.getActualQ(), 1e-9), "both recipes agree on actual_q at rest")
    r.disconnect()
    r2.disconnect()
elif mode == "urx":
    import urx

    rob = urx.URRobot("127.0.0.1", use_rt=True)
    time.sleep(0.3)
    q0 = rob.getj()
    check(close(q0, [0.0, -1.57, 1.57, -1.57, -1.57, 0.0], 1e-9), "urx getj = the emulator's q0: %s" % q0)
    check(rob.is_running(), "urx sees the robot running (robot mode data parsed)")
    s = socket.create_connection(("127.0.0.1", P(30003)))
    th = stream_speedj(s, 1.5)
    time.sleep(0.8)
    jd = rob.secmon.get_joint_data(wait=True)
    qd = [jd["qd_actual%d" % i] for i in range(6)]
    check(close(qd, QD, 1e-3), "urx joint data qd_actual = commanded (%s)" % [round(v, 4) for v in qd])
    q = rob.getj()
    # After 0.8 s (+ up to one 10 Hz sample): displacement between QD·(0.8 − 0.1) and QD·0.9.
    ok = all(abs(q[i] - q0[i]) <= abs(QD[i]) * 0.9 + 1e-6 and abs(q[i] - q0[i]) >= abs(QD[i]) * 0.6 - 1e-6 for i in range(6))
    check(ok, "urx getj advanced by the integral of the commanded speed")
    if rob.rtmon is not None:
        ts1, rq1 = rob.rtmon.q_actual(wait=True, timestamp=True)
        time.sleep(0.2)
        ts2, rq2 = rob.rtmon.q_actual(wait=True, timestamp=True)
        fd = [(b - a) / (ts2 - ts1) for a, b in zip(rq1, rq2)]
        check(close(fd, QD, 0.03), "urx real-time monitor: finite-difference speed of q_actual = commanded (%s)" % [round(v, 3) for v in fd])
    th.join()
    s.sendall(b"stopj(4.0)\n")
    time.sleep(0.5)
    jd = rob.secmon.get_joint_data(wait=True)
    check(close([jd["qd_actual%d" % i] for i in range(6)], [0] * 6, 1e-9), "urx: qd_actual zero after stopj")
else:
    sys.exit("usage: ur_clients_check.py rtde|urx")

print("%s: %d failure(s)" % (mode, len(failures)), flush=True)
os._exit(1 if failures else 0)  # urx leaves non-daemon threads behind
