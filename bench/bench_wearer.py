"""What a wearer costs: building its models once, finding them again, and a band plan with it.

Run: python bench/bench_wearer.py [N]  (medians and p99 per call [us]; N samples each, default
2000; the builds 50 times).
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from timing import row, sample  # noqa: E402

from exoserve.api import schemas  # noqa: E402
from exoserve.api.service import Service  # noqa: E402
from exoserve.api.settings import ServiceSettings  # noqa: E402
from exoserve.model.config import load_config  # noqa: E402
from exoserve.model.wearer import resolve_wearer  # noqa: E402
from exoserve.stiffness.exoskeleton import Exoskeleton  # noqa: E402

BAND = {"kind": "band", "anchor": [0.35, -0.25, -0.75], "stiffness": 100.0}
Q = [0.698, 0.262, 0.785, 0.175]  # (40, 15, 45, 10) deg


def main() -> None:
    n = int(sys.argv[1]) if len(sys.argv) > 1 else 2000
    cfg = load_config()
    man = resolve_wearer(cfg, "male_75kg")
    half = resolve_wearer(cfg, "male_75kg_half")
    print(row("Exoskeleton(cfg), empty", sample(lambda: Exoskeleton(cfg), 50, warmup=3)))
    print(row("Exoskeleton(cfg, man), support 1", sample(lambda: Exoskeleton(cfg, man), 50, warmup=3)))
    print(row("Exoskeleton(cfg, man), support 0.5", sample(lambda: Exoskeleton(cfg, half), 50, warmup=3)))
    service = Service(ServiceSettings(plan_deadline_ms=1000.0))
    own = {"profile": "male_75kg", "body_mass": 82.0}
    print(row("Service.with_wearer, cached profile", sample(lambda: service.with_wearer("male_75kg"), n)))
    for name, wearer in (("none", None), ("male_75kg", "male_75kg"), ("own wearer", own)):
        body = {"q": Q, "target": BAND, **({} if wearer is None else {"wearer": wearer})}
        req = schemas.PlanRequest.model_validate(body)
        print(row(f"Service.plan band, wearer {name}", sample(lambda r=req: service.plan(r), n)))
    _, res = service.plan(schemas.PlanRequest.model_validate({"q": Q, "target": BAND, "wearer": "male_75kg"}))
    print(
        f"(band plan with the man: status {res.status}, pressures {np.round(res.pressure_a, 1)} / "
        f"{np.round(res.pressure_b, 1)} kPa)"
    )


if __name__ == "__main__":
    main()
