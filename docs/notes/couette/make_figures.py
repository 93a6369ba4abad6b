"""The figures and numbers of docs/couette_cell.md (run once, from the repository root):

    nice -n 5 python docs/notes/couette/make_figures.py [--size docs] [--runs DIR]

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
args = parser.parse_args()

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
