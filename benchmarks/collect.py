"""Collect benchmarks/results/*.md into BENCHMARKS.md (one section per benchmark, fixed order).

    python benchmarks/collect.py

Each benchmark script writes its own results file with machine, preset and command; this script
only concatenates them, so BENCHMARKS.md always shows the last measured numbers.
"""
from __future__ import annotations

import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from scan2cad_jrd.io.atomic import write_text_atomic  # noqa: E402

ORDER = ["synth_shapes", "scanner", "database", "ingest", "deformation", "contact_floor", "ido", "default_model", "bundled_model_tables", "paper_tables", "source_codes", "zero_shot", "image_cage_timing", "image_cage_tables", "frontend", "floor", "yaw", "test_time_fit", "confidence_calibration", "reconstructed_rooms", "real_rooms", "real_cad", "retrieval_index", "scale", "photos", "pipeline", "cli_startup", "reliability"]

HEADER = """# Benchmarks

Every number here was printed by a script in `benchmarks/` and written to `benchmarks/results/<name>.md`
with the machine, preset and command that produced it; `python benchmarks/collect.py` assembles this
page. Timings come from the project's 2-core CPU machines, often while other work was running: compare
the ratios measured side by side in one run, not absolute numbers across sections.

"""


def main() -> None:
    results = ROOT / "benchmarks" / "results"
    names = [n for n in ORDER if (results / f"{n}.md").is_file()]
    names += sorted(p.stem for p in results.glob("*.md") if p.stem not in ORDER)
    parts = [HEADER]
    for n in names:
        text = (results / f"{n}.md").read_text().strip()
        # every heading one level down: each results file becomes a section of this page
        lines = ["#" + ln if ln.startswith("#") else ln for ln in text.splitlines()]
        parts.append("\n".join(lines) + "\n")
    write_text_atomic(ROOT / "BENCHMARKS.md", "\n".join(parts))


if __name__ == "__main__":
    main()
