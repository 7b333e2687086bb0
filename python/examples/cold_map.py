"""Build a topological map from a COLD table, plot it, and localize a second sequence on it.

Run from the repository's root after `pip install ./python` (matplotlib is optional: without it there is no
figure):

    python python/examples/cold_map.py                  # the tables in ../shared/data/cold
    python python/examples/cold_map.py path/to/cold     # or elsewhere

The COLD tables hold 18 object scores per frame as features; a feature file of `topomap extract`
(1024-d GoogLeNet features) reads the same way.
"""

import sys
from pathlib import Path

import numpy as np

import topomap

data = Path(sys.argv[1] if len(sys.argv) > 1 else "../shared/data/cold")

# %% Map the first sequence: the defaults of `topomap map` (λ = 0.9 m, α = 0.01, τ = 1, γ = 0.5, β = 0.1).
run = topomap.read_features(data / "freiburg_seq1_cloudy1.csv")
m = topomap.Map(dims=2, features=run["features"].shape[1])
m.step_many(run["positions"], run["features"])
print(f"{len(run['positions'])} frames -> {len(m)} nodes, {len(m.edges)} edges")
m.save("freiburg.map")  # the file `topomap map --input freiburg_seq1_cloudy1.csv` writes

# %% Localize the frames of another run: each frame's 5 most active nodes (Eqs. 7-10).
other = topomap.read_features(data / "freiburg_seq2_cloudy2.csv")
ids, scores = m.localize(other["features"], top=5)
# Most COLD frames score no object at all (all-zero features): among them localization is chance, as
# `topomap localize` warns. Show a few frames that do see objects.
seeing = np.flatnonzero(other["features"].any(axis=1))
for k in seeing[:: max(1, len(seeing) // 5)][:5]:
    print(f"frame {k} at {other['positions'][k].round(2)}: nodes {ids[k].tolist()}, best {scores[k, 0]:.4f}")

# A frame is localized correctly when a node within λ of where it was taken is among its top nodes; frames
# with no node within λ are left out, as `topomap localize` does when it prints TOP-1 and TOP-5.
lam = m.params["lambda"]
near = np.linalg.norm(other["positions"][:, None, :] - m.positions[None, :, :], axis=2) <= lam
scored = near.any(axis=1)
hits = np.take_along_axis(near, ids, axis=1)
print(
    f"TOP-1 {hits[scored, 0].mean():.4f}  TOP-5 {hits[scored].any(axis=1).mean():.4f}  "
    f"({scored.sum()} of {len(ids)} frames have a node within λ)"
)

# %% Plot the map over both trajectories (the paper's Fig. 2), if matplotlib is installed.
try:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
except ImportError:
    print("matplotlib is not installed: no figure")
else:
    fig, ax = plt.subplots(figsize=(8, 6))
    ax.plot(*run["positions"].T, lw=0.8, label="seq1_cloudy1 (mapped)")
    ax.plot(*other["positions"].T, lw=0.8, label="seq2_cloudy2 (localized)")
    for a, b in m.edges:
        ax.plot(*m.positions[[a, b]].T, color="black", lw=0.6)
    ax.scatter(*m.positions.T, s=12, color="black", zorder=3, label="nodes")
    ax.set_aspect("equal")
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    ax.legend()
    fig.savefig("freiburg.png", dpi=120, bbox_inches="tight")
    print("figure: freiburg.png")
