"""A fitness rubber band at the hand, through the light client: what a VR scene asks for.

    python examples/band.py [URL]        # default http://127.0.0.1:8000 (exoserve serve)

Reads the model (the right arm's joints), puts the arm at a pose, plans the pressures [kPa]
that make the hand feel a band of 100 N/m to its anchor, checks them with /v1/stiffness (the
stiffness along the band, 1 / (c^T C c) with C the Cartesian compliance [m/N], is what was
asked for), then streams plans while the arm moves, as a game's frame loop does, with the
stream's slew: the command to send to the valves. Prints one line per step; exits 1 if the
service answers but a check fails.
"""

from __future__ import annotations

import sys

from exoserve_client import Client, ExoserveError, Slew, band

URL = sys.argv[1] if len(sys.argv) > 1 else "http://127.0.0.1:8000"
ANCHOR = [0.35, -0.25, -0.75]  # where the band is tied [m, robot frame]
STIFFNESS = 100.0  # [N/m]


def along(c: list[float], compliance: list[list[float]]) -> float:
    """The stiffness [N/m] along unit direction c of a Cartesian compliance [m/N]."""
    cc = sum(c[i] * compliance[i][j] * c[j] for i in range(3) for j in range(3))
    return 1.0 / cc


def main() -> int:
    with Client(URL, timeout=10) as client:
        health = client.health()
        print(f"service {health.version} ({health.status})")
        arm = next(a for a in client.model().arms if a.name == "right")
        # the middle of each joint's actuation range [rad]: a pose the muscles can hold
        q = [(j.actuation_range[0] + j.actuation_range[1]) / 2 for j in arm.joints]
        print("pose [rad]", [round(x, 3) for x in q])
        kin = client.kinematics(q)
        print("hand [m]", [round(x, 3) for x in kin.position])

        plan = client.plan(q, band(ANCHOR, STIFFNESS))
        print(f"plan {plan.status}: {plan.achieved_stiffness:.3f} N/m asked {STIFFNESS:.0f}")
        print("pressure_a [kPa]", [round(p, 1) for p in plan.pressure_a])
        print("pressure_b [kPa]", [round(p, 1) for p in plan.pressure_b])
        if plan.status != "ok" or plan.direction is None:
            print(f"no band here: {plan.message}")
            return 1

        felt = client.stiffness(q, plan.pressure_a, plan.pressure_b)
        if felt.cartesian_compliance is None:
            print(f"the arm is not stable at these pressures ({felt.status})")
            return 1
        k = along(plan.direction, felt.cartesian_compliance)
        print(f"stiffness along the band at those pressures: {k:.3f} N/m")
        if abs(k - STIFFNESS) > 1e-6 * STIFFNESS:
            return 1

        # The frame loop, as a game's at 90 Hz: one plan per frame over the stream while the arm
        # moves along J2 (about 1 rad/s), each the smallest change from the last frame's
        # (objective smooth). What goes to the valves is the stream's command (slew): it
        # follows the plans no faster than the valves' rate over the frames' t, starting from
        # the pressures the valves are at (here the plan above). Every message carries t.
        j2 = arm.joints[1].actuation_range
        rate = client.model().actuator.valve_max_rate  # [kPa/s]
        slew = Slew(rate, start=(plan.pressure_a, plan.pressure_b))
        with client.stream(slew=slew) as stream:
            for i in range(5):
                qi = [q[0], q[1] + (j2[1] - j2[0]) * 0.006 * (i + 1), q[2], q[3]]
                p = stream.plan(qi, band(ANCHOR, STIFFNESS), objective="smooth", t=(i + 1) / 90)
                print(f"frame {i}: {p.status} {p.achieved_stiffness or 0:.1f} N/m", end="")
                print(f" plan pressure_a {[round(x) for x in p.pressure_a]} kPa", end="")
                command = [round(x) for x in stream.command.pressure_a]
                print(f" command {command} kPa{' (slewing)' if stream.command.slewing else ''}")
    return 0


if __name__ == "__main__":
    try:
        sys.exit(main())
    except ExoserveError as exc:
        print(f"exoserve: {exc}", file=sys.stderr)
        sys.exit(2)
