#!/usr/bin/env python3
"""Drive pickcell-ursim with SDU's ur_rtde 1.6.5 Python bindings and assert the results.

ur_rtde hard-codes the ports (RTDE 30004, dashboard 29999, script 30003), so the simulator
must serve the standard ports on its own loopback address:

    pickcell-ursim --host 127.0.0.7 --duration-s 60 &
    python3 scripts/ur_rtde_check.py 127.0.0.7

Needs `pip install ur-rtde==1.6.5` (Python 3.11 wheel). Exits 0 when every check passed and
prints one line per check, then a closing 'N passed, 0 failed' line.
"""

import math
import sys
import time

import dashboard_client
import rtde_control
import rtde_receive

PASSED = []


def check(name, condition, detail=""):
    if not condition:
        print(f"FAIL {name} {detail}", flush=True)
        print(f"{len(PASSED)} passed, 1 failed", flush=True)
        sys.exit(1)
    PASSED.append(name)
    print(f"ok   {name}", flush=True)


def wait_for(predicate, limit_s=3.0):
    deadline = time.monotonic() + limit_s
    while time.monotonic() < deadline:
        if predicate():
            return True
        time.sleep(0.01)
    return predicate()


def max_diff(a, b):
    return max(abs(x - y) for x, y in zip(a, b))


def main(host):
    dash = dashboard_client.DashboardClient(host)
    dash.connect(2000)
    check("dashboard connects", dash.isConnected())
    check("dashboard robotmode POWER_OFF at boot", "POWER_OFF" in dash.robotmode(), dash.robotmode())
    dash.powerOn()
    check("power on reaches IDLE", wait_for(lambda: "IDLE" in dash.robotmode()), dash.robotmode())
    dash.brakeRelease()
    check("brake release reaches RUNNING", wait_for(lambda: "RUNNING" in dash.robotmode()), dash.robotmode())
    check("dashboard safetymode NORMAL", "NORMAL" in dash.safetymode(), dash.safetymode())
    check("dashboard remote control", dash.isInRemoteControl())
    check("dashboard serial number", dash.getSerialNumber().isdigit(), dash.getSerialNumber())

    rr = rtde_receive.RTDEReceiveInterface(host)
    check("receive connects", rr.isConnected())
    t0 = rr.getTimestamp()
    time.sleep(0.2)
    t1 = rr.getTimestamp()
    check("receive timestamps advance", t1 > t0, f"{t0} -> {t1}")
    check("receive robot mode RUNNING", rr.getRobotMode() == 7, str(rr.getRobotMode()))
    check("receive safety mode NORMAL", rr.getSafetyMode() == 1, str(rr.getSafetyMode()))
    q0 = rr.getActualQ()
    check("receive actual_q has 6 joints", len(q0) == 6, str(q0))

    rc = rtde_control.RTDEControlInterface(host)
    check("control connects and the script runs", rc.isConnected() and rc.isProgramRunning())
    check("runtime_state PLAYING", rr.getRuntimeState() == 2, str(rr.getRuntimeState()))

    target_q = list(q0)
    target_q[0] += 0.2
    target_q[5] -= 0.1
    check("moveJ returns True", rc.moveJ(target_q, 1.05, 1.4))
    check("moveJ arrived", wait_for(lambda: max_diff(rr.getActualQ(), target_q) < 1e-6), str(rr.getActualQ()))

    pose = rr.getActualTCPPose()
    target_pose = list(pose)
    target_pose[2] -= 0.05
    target_pose[0] += 0.03
    check("moveL returns True", rc.moveL(target_pose, 0.25, 1.2))
    check(
        "moveL arrived",
        wait_for(lambda: max_diff(rr.getActualTCPPose()[:3], target_pose[:3]) < 1e-6),
        str(rr.getActualTCPPose()),
    )

    far_pose = list(rr.getActualTCPPose())
    far_pose[2] -= 0.2
    start_z = far_pose[2] + 0.2
    check("async moveL returns True", rc.moveL(far_pose, 0.1, 1.0, True))
    time.sleep(0.4)
    rc.stopL(2.0)  # returns None in 1.6.5
    time.sleep(0.3)
    z_a = rr.getActualTCPPose()[2]
    time.sleep(0.2)
    z_b = rr.getActualTCPPose()[2]
    check("stopL stopped the arm", abs(z_a - z_b) < 1e-9, f"{z_a} vs {z_b}")
    check("stopL stopped it short of the target", z_a > far_pose[2] + 0.05 and z_a < start_z, f"z {z_a}")

    check("dashboard programState PLAYING", "PLAYING" in dash.programState(), dash.programState())
    rc.stopScript()
    check("stopScript stops the program", wait_for(lambda: rr.getRuntimeState() != 2), str(rr.getRuntimeState()))
    rc.disconnect()
    rr.disconnect()
    dash.powerOff()
    check("power off", wait_for(lambda: "POWER_OFF" in dash.robotmode()), dash.robotmode())
    dash.disconnect()
    print(f"{len(PASSED)} passed, 0 failed", flush=True)


if __name__ == "__main__":
    if len(sys.argv) != 2:
        print("usage: ur_rtde_check.py HOST", file=sys.stderr)
        sys.exit(2)
    main(sys.argv[1])
