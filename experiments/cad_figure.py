"""Figure of docs/cad.md: the CAD of the 10-obstacle map of `cad_targets.py`, its
cells, exit windows (red: a proper part of a larger face) and the field's
streamlines with a few trajectories.

    python experiments/cad_figure.py [--out docs/img/cad.png]
"""

from __future__ import annotations

import argparse
import os
import sys

sys.path.insert(0, os.path.join(os.path.dirname(__file__), ".."))
sys.path.insert(0, os.path.dirname(__file__))

import matplotlib  # noqa: E402

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

import jaxfield as jf  # noqa: E402
from jaxfield import cad as jc  # noqa: E402
from cad_targets import BOX, GOAL, free_starts, obstacles  # noqa: E402


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--out", default="docs/img/cad.png")
    a = ap.parse_args()
    cad = jc.decompose(obstacles(), BOX)
    field = jc.build_field(cad, GOAL)
    starts = free_starts(cad, 12, seed=3)
    r = jf.rollout(field, starts, dt=0.02, steps=4000, save_every=4)
    fig, axs = plt.subplots(1, 2, figsize=(14, 7))
    jc.plot(cad, field, ax=axs[0], density=0.0001, show_faces=True)
    axs[0].set_title(f"CAD: {len(cad.cells)} free 2-cells, {len(cad.critical)} critical "
                     "values;\nexit faces (red: windows in a larger face)")
    jc.plot(cad, field, ax=axs[1], trajectories=np.asarray(r.positions), show_faces=False)
    axs[1].set_title("field streamlines and 12 trajectories (RK4, dt = 0.02)")
    fig.tight_layout()
    fig.savefig(a.out, dpi=110)
    print(a.out)


if __name__ == "__main__":
    main()
