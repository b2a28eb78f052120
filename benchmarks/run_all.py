"""Run every benchmark (``benchmarks/bench_*.py``) and print one combined table.

Each module defines ``main() -> list[dict]`` and runs in a process of its own; a row is
``dict(stage, figure, value, baseline, ratio, unit)`` where ``baseline`` was measured in
the same run (or is a fixed budget, e.g. 1.6 ms per frame) and ``ratio = value / baseline``.

Usage::

    .venv/bin/python benchmarks/run_all.py            # every bench_*.py
    .venv/bin/python benchmarks/run_all.py detect     # only bench_detect.py
"""

from __future__ import annotations

import importlib.util
import json
import math
import subprocess
import sys
import time
import traceback
from pathlib import Path

HERE = Path(__file__).resolve().parent
ROOT = HERE.parent
COLUMNS = ("stage", "figure", "value", "baseline", "ratio", "unit")


def discover(names=None) -> list[Path]:
    """The ``bench_*.py`` files here (optionally only those named ``bench_<name>.py``)."""
    files = sorted(HERE.glob("bench_*.py"))
    if names:
        wanted = {n.removeprefix("bench_").removesuffix(".py") for n in names}
        files = [f for f in files if f.stem.removeprefix("bench_") in wanted]
        missing = wanted - {f.stem.removeprefix("bench_") for f in files}
        if missing:
            raise SystemExit(f"no benchmark named {', '.join(sorted(missing))} in {HERE}")
    return files


def load(path: Path):
    """Import a benchmark module from its file."""
    for p in (str(ROOT), str(HERE)):
        if p not in sys.path:
            sys.path.insert(0, p)
    spec = importlib.util.spec_from_file_location(path.stem, path)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def _fmt(value) -> str:
    if value is None:
        return ""
    if isinstance(value, str):
        return value
    v = float(value)
    if math.isnan(v):
        return "nan"
    if v == 0:
        return "0"
    if abs(v) >= 1000:
        return f"{v:.0f}"
    return f"{v:.4g}"


def format_table(rows) -> str:
    """A fixed-width text table of benchmark rows."""
    cells = [COLUMNS] + [tuple(_fmt(r.get(c)) for c in COLUMNS) for r in rows]
    widths = [max(len(row[i]) for row in cells) for i in range(len(COLUMNS))]
    right = {2, 3, 4}
    lines = []
    for k, row in enumerate(cells):
        lines.append("  ".join(v.rjust(w) if i in right else v.ljust(w)
                               for i, (v, w) in enumerate(zip(row, widths, strict=True))))
        if k == 0:
            lines.append("  ".join("-" * w for w in widths))
    return "\n".join(lines)


def check_rows(rows, source) -> list[dict]:
    if not isinstance(rows, (list, tuple)):
        raise TypeError(
            f"{source}: main() returned {type(rows).__name__}, not a list of rows "
            f"dict({', '.join(COLUMNS)}); return the rows and let run_all print them"
        )
    for r in rows:
        if not isinstance(r, dict):
            raise TypeError(f"{source}: row {r!r} is not a dict")
        missing = [c for c in COLUMNS if c not in r]
        if missing:
            raise TypeError(f"{source}: row {r} lacks {missing}")
    return list(rows)


def run_isolated(path: Path) -> list[dict]:
    """``main()`` of one benchmark in a process of its own (one benchmark's state — bpy
    loaded with its threads, warm caches, a fragmented heap — must not time another's),
    its rows passed back as JSON."""
    code = ("import json, sys; sys.path[:0] = [sys.argv[1], sys.argv[2]]; "
            "from run_all import check_rows, load; from pathlib import Path; "
            "p = Path(sys.argv[3]); rows = check_rows(load(p).main(), p.name); "
            "print('\\n@@rows ' + json.dumps(rows, default=float))")
    run = subprocess.run([sys.executable, "-c", code, str(ROOT), str(HERE), str(path)],
                         capture_output=True, text=True, cwd=ROOT)
    sys.stderr.write(run.stderr)
    marker = run.stdout.rfind("\n@@rows ")
    if run.returncode != 0 or marker < 0:
        raise RuntimeError(f"{path.name} exited with {run.returncode}: "
                           f"{run.stderr.strip().splitlines()[-1:] or run.stdout[-300:]}")
    return json.loads(run.stdout[marker + len("\n@@rows "):])


def main(argv=None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    rows, failed = [], []
    for path in discover(argv):
        start = time.perf_counter()
        print(f"running {path.name} ...", file=sys.stderr, flush=True)
        try:
            rows.extend(run_isolated(path))
        except Exception:  # a broken benchmark must not hide the others
            traceback.print_exc()
            failed.append(path.name)
        print(f"  {path.name}: {time.perf_counter() - start:.1f} s", file=sys.stderr, flush=True)
    print(format_table(rows))
    if failed:
        print(f"\nfailed: {', '.join(failed)}", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
