"""Per-point cost of the model: X + J + G for one arm, and the full stiffness chain.

Run: python bench/bench_model.py  (prints medians and p99 per call; ratios against raw
Pinocchio calls measured in the same process).
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import pinocchio as pin

sys.path.insert(0, str(Path(__file__).resolve().parent))
from timing import row, sample, summary  # noqa: E402

from exoserve.stiffness.exoskeleton import Exoskeleton  # noqa: E402

N = 20_000


def main() -> None:
    exo = Exoskeleton.default()
    arm = exo.arm("right")
    chain = arm.chain
    model, data, fid = chain.model, chain.model.createData(), chain.frame_id
    rng = np.random.default_rng(0)
    qs = [rng.uniform(arm.joints.qmin + 0.05, arm.joints.qmax - 0.05) for _ in range(64)]
    pas = [rng.uniform(0, 600, 4) for _ in range(64)]
    pbs = [rng.uniform(0, 600, 4) for _ in range(64)]
    it = iter(range(10**9))

    def raw_pinocchio():
        q = qs[next(it) & 63]
        pin.computeJointJacobians(model, data, q)
        pin.updateFramePlacement(model, data, fid)
        pin.getFrameJacobian(model, data, fid, pin.ReferenceFrame.LOCAL_WORLD_ALIGNED)
        pin.computeGeneralizedGravity(model, data, q)

    def xjg():
        arm.kinematics(qs[next(it) & 63])

    def chain_full():
        i = next(it) & 63
        arm.stiffness(qs[i], pas[i], pbs[i])

    base = sample(raw_pinocchio, N)
    kin = sample(xjg, N)
    full = sample(chain_full, N)
    print(f"exoserve model benchmark (right arm, {N} calls each, one process)")
    print(row("baseline: raw Pinocchio X+J+G calls", base))
    print(row("Arm.kinematics (X, J, G, checked)", kin))
    print(row("Arm.stiffness (X,J + muscles + Bc, Kc, ellipsoid)", full))
    b, k, f = summary(base)["median_us"], summary(kin)["median_us"], summary(full)["median_us"]
    print(f"ratio kinematics / raw Pinocchio: {k / b:.2f}x;  full chain / raw Pinocchio: {f / b:.2f}x")


if __name__ == "__main__":
    main()
