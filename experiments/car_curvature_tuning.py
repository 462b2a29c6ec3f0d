"""Is the field followable by a car of turning radius 0.5 m, before and after
tuning for curvature? (issue 8 x issue 5)

Office map: `nh.curvature_check(field, r_min=0.5)` (20,000 samples of the free
space: max |kappa| of the integral curves and the fraction above 1 / r_min) for
the default field and for `jf.tune(field, starts, loss="curvature", steps=150)`
on 256 random starts. Prints JSON.

    python experiments/car_curvature_tuning.py      (~3 min on 2 cores)
"""

import json
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))

import jaxfield as jf  # noqa: E402
from jaxfield import nonholonomic as nh  # noqa: E402
from maps import sample_free  # noqa: E402


def main():
    env = jf.example_environment()
    field = jf.build_field(env)
    starts = sample_free(env, 256, seed=1)
    tuned, hist = jf.tune(field, starts, loss="curvature", steps=150, learning_rate=0.1)
    out = {}
    for label, f in (("default", field), ("tuned for curvature", tuned)):
        c = nh.curvature_check(f, 0.5)
        out[label] = dict(max_curvature=c.max_curvature, fraction_over=c.fraction_over,
                          certified=bool(jf.certify(f).ok))
    out["training loss"] = [float(hist.loss[0]), float(hist.loss[hist.best_step])]
    print(json.dumps(out, indent=1))


if __name__ == "__main__":
    main()
