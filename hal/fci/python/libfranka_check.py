"""libfranka 0.9.2 itself (the panda-python wheel's `panda_py.libfranka`) against an
FCI emulator at HOST: the handshake, a sane state (O_T_EE = FK(q) with the Franka Hand,
from the Panda's published modified DH parameters, independent of our code), the
setters, 2 s of torque control with a Python callback at 1 kHz, a reflex that
surfaces as libfranka's control exception, automatic error recovery, and the hand.

    python libfranka_check.py HOST            # the checks; one JSON line; exit 0 if all pass
    python libfranka_check.py HOST --script   # only the fixed sequence the byte-for-byte test replays

Prints one JSON object: each check's result and the figures behind it.
"""
import json
import math
import sys

import numpy as np
import panda_py.libfranka as lf

# Modified DH (Craig): a, d, alpha per joint; flange d; the Franka Hand on the flange.
DH = [(0, 0.333, 0), (0, 0, -math.pi / 2), (0, 0.316, math.pi / 2), (0.0825, 0, math.pi / 2),
      (-0.0825, 0.384, -math.pi / 2), (0, 0, math.pi / 2), (0.088, 0, math.pi / 2)]
FLANGE_D = 0.107
HAND_YAW = -math.pi / 4
TCP_D = 0.1034

# The values both clients set in the byte-for-byte comparison (imagemanip's
# `Setup::default()` and `[arm.fci]` defaults).
LOWER_T = [20.0, 20.0, 18.0, 18.0, 16.0, 14.0, 12.0]
UPPER_T = [20.0, 20.0, 18.0, 18.0, 16.0, 14.0, 12.0]
LOWER_F = [20.0, 20.0, 20.0, 25.0, 25.0, 25.0]
UPPER_F = [20.0, 20.0, 20.0, 25.0, 25.0, 25.0]
K_THETA = [3000.0, 3000.0, 3000.0, 2500.0, 2500.0, 2000.0, 2000.0]
K_X = [3000.0, 3000.0, 3000.0, 300.0, 300.0, 300.0]
IDENTITY = [1.0, 0, 0, 0, 0, 1.0, 0, 0, 0, 0, 1.0, 0, 0, 0, 0, 1.0]
SCRIPT_TICKS = 100


def mdh(a, d, alpha, theta):
    ca, sa, ct, st = math.cos(alpha), math.sin(alpha), math.cos(theta), math.sin(theta)
    return np.array([[ct, -st, 0, a], [st * ca, ct * ca, -sa, -d * sa], [st * sa, ct * sa, ca, d * ca], [0, 0, 0, 1]])


def fk(q):
    t = np.eye(4)
    for (a, d, alpha), qi in zip(DH, q):
        t = t @ mdh(a, d, alpha, qi)
    t = t @ mdh(0, FLANGE_D, 0, 0)
    hand = np.eye(4)
    hand[:3, :3] = [[math.cos(HAND_YAW), -math.sin(HAND_YAW), 0], [math.sin(HAND_YAW), math.cos(HAND_YAW), 0], [0, 0, 1]]
    hand[2, 3] = TCP_D
    return t @ hand


def setters(robot):
    robot.set_collision_behavior(LOWER_T, UPPER_T, LOWER_F, UPPER_F)
    robot.set_joint_impedance(K_THETA)
    robot.set_cartesian_impedance(K_X)
    robot.set_ee(IDENTITY)
    robot.set_k(IDENTITY)
    robot.set_load(0.0, [0.0, 0.0, 0.0], [0.0] * 9)


def script(host):
    """The fixed sequence: connect, the six setters, SCRIPT_TICKS of zero torque."""
    robot = lf.Robot(host)
    setters(robot)
    n = [0]

    def zero(state, dt):
        n[0] += 1
        t = lf.Torques([0.0] * 7)
        t.motion_finished = n[0] >= SCRIPT_TICKS
        return t

    robot.control(zero)
    return {"ticks": n[0]}


def checks(host):
    out = {}
    robot = lf.Robot(host)
    out["server_version"] = robot.server_version()
    s = robot.read_once()
    o_t_ee = np.array(s.O_T_EE).reshape(4, 4).T  # column-major
    out["fk_error"] = float(np.abs(o_t_ee - fk(s.q)).max())
    out["mode_at_start"] = str(s.robot_mode)
    setters(robot)

    # 2 s of torque control: hold the start posture with a joint PD.
    q0 = np.array(s.q)
    k = np.array([300.0, 300.0, 300.0, 300.0, 125.0, 75.0, 25.0])
    d = np.array([25.0, 25.0, 25.0, 25.0, 15.0, 12.0, 7.0])
    ticks, times, rates = [0], [], []

    def hold(state, dt):
        ticks[0] += 1
        times.append(state.time.to_msec())
        rates.append(state.control_command_success_rate)
        tau = k * (q0 - np.array(state.q)) - d * np.array(state.dq)
        t = lf.Torques(tau.tolist())
        t.motion_finished = ticks[0] >= 2000
        return t

    robot.control(hold)
    s = robot.read_once()
    out["control_ticks"] = ticks[0]
    out["control_ms"] = times[-1] - times[0]
    out["success_rate_min"] = min(rates[10:])
    out["hold_drift"] = float(np.abs(np.array(s.q) - q0).max())
    out["mode_after_control"] = str(s.robot_mode)

    # A reflex: 5 Nm on the last joint with nothing to hold it, past its velocity limit.
    def spin(state, dt):
        return lf.Torques([0, 0, 0, 0, 0, 0, 5.0])

    try:
        robot.control(spin)
        out["reflex"] = "no exception"
    except Exception as e:  # libfranka's ControlException
        out["reflex"] = f"{type(e).__name__}: {e}"
    out["mode_after_reflex"] = str(robot.read_once().robot_mode)
    robot.automatic_error_recovery()
    for _ in range(50):
        s = robot.read_once()
        if s.robot_mode == lf.RobotMode.kIdle:
            break
    out["mode_after_recovery"] = str(s.robot_mode)
    out["errors_after_recovery"] = str(s.current_errors)

    hand = lf.Gripper(host)
    out["gripper_version"] = hand.server_version()
    out["homing"] = hand.homing()
    out["width_after_homing"] = hand.read_once().width
    out["move"] = hand.move(0.04, 0.1)
    out["width_after_move"] = hand.read_once().width
    out["grasp"] = hand.grasp(0.02, 0.1, 20.0)
    out["max_width"] = hand.read_once().max_width

    IDLE = str(lf.RobotMode.kIdle)
    passed = {
        "server_version": out["server_version"] == 5,
        "fk": out["fk_error"] < 1e-9,
        "idle": out["mode_at_start"] == IDLE and out["mode_after_control"] == IDLE,
        "control": out["control_ticks"] == 2000 and out["hold_drift"] < 0.01,
        "reflex": "motion aborted by reflex" in out["reflex"] and "joint_velocity_violation" in out["reflex"]
        and out["mode_after_reflex"] == str(lf.RobotMode.kReflex),
        "recovery": out["mode_after_recovery"] == IDLE,
        "gripper": out["gripper_version"] == 3 and out["homing"] and out["move"]
        and abs(out["width_after_homing"] - 0.08) < 1e-3 and abs(out["width_after_move"] - 0.04) < 2e-3,
    }
    out["passed"] = passed
    return out, all(passed.values())


def main():
    host = sys.argv[1]
    if "--script" in sys.argv:
        print(json.dumps(script(host)))
        return 0
    out, ok = checks(host)
    print(json.dumps(out))
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
