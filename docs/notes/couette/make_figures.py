"""The figures and numbers of docs/couette_cell.md (run once, from the repository root):

    nice -n 5 python docs/notes/couette/make_figures.py [--size docs] [--runs DIR]
    nice -n 5 python docs/notes/couette/make_figures.py --movie

Runs (or reuses, in ``--runs``) the cells of ``epmflow.paper.beyond.CELL_SIZES[size]``, draws
the four figures against the bulk flow curve of docs/flowcurve.md
(``epmflow.analysis.couette_cell.reference_flow_curve``), writes them to
docs/figures/couette_cell_*.png and the numbers to docs/notes/couette/numbers.txt.
"""

import argparse
import shutil
import tempfile
import time
from pathlib import Path

from epmflow.analysis.couette_cell import reference_flow_curve
from epmflow.paper.beyond import CELL_SIZES, cell_figures, make_cell_runs

ROOT = Path(__file__).resolve().parents[3]

parser = argparse.ArgumentParser()
parser.add_argument("--size", default="docs", choices=sorted(CELL_SIZES))
parser.add_argument("--runs", default=str(Path(tempfile.gettempdir()) / "epmflow-cell-runs"))
parser.add_argument("--out", default=str(ROOT / "docs" / "figures"))
parser.add_argument("--movie", action="store_true",
                    help="only the movie: a gap of 16 at sigma_i 0.3, 200 tau, 20 frames")
args = parser.parse_args()

if args.movie:  # a small run with snapshots, drawn by epmflow animate's code
    import epmflow
    from epmflow.plotting.movie import animate_run

    cfg = epmflow.default_config("channel").replace(
        lattice={"lx": 48, "ly": 16}, loading={"protocol": "couette_cell", "wall_stress": 0.3},
        couette_cell={"inner_radius": 16.0},
        run={"t_end": 200.0, "record_interval": 5.0, "snapshots": True, "progress": False},
        channel={"transient": 50.0})
    ds = epmflow.simulate(cfg)
    path = Path(args.out) / "couette_cell.gif"
    animate_run(ds, path, fps=6, max_frames=20, dpi=64, progress=False)
    print("wrote", path)
    raise SystemExit(0)

t0 = time.perf_counter()
runs = make_cell_runs(args.size, Path(args.runs) / args.size, progress=False)
t_runs = time.perf_counter() - t0
with tempfile.TemporaryDirectory() as tmp:
    entries, numbers = cell_figures(runs, reference_flow_curve(), tmp, prefix="couette_")
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    for e in entries:
        shutil.copy(e["png"], out / Path(e["png"]).name)
        print("wrote", out / Path(e["png"]).name)
text = [f"size {args.size}: {CELL_SIZES[args.size]}", f"runs: {t_runs:.0f} s", ""]
for e in entries:
    text += [e["title"], *("  " + line for line in e["numbers"]), ""]
text += [numbers.to_dataframe().to_string()]
note = ROOT / "docs" / "notes" / "couette" / f"numbers-{args.size}.txt"
if args.out == str(ROOT / "docs" / "figures"):
    note.write_text("\n".join(text) + "\n")
    print("wrote", note)
print("\n".join(text))
