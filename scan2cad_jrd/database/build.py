"""Build a source database: discover models, prepare each, stream them into the HDF5 file, write
the build report beside it.

A build never stops on one bad model: a model that fails to load, has no faces, or has nothing
usable left after cleaning is skipped with its reason in the report; every change made to a kept
model (parts dropped, merged, thickened) is logged and listed there too.
"""
from __future__ import annotations

import logging
import time
from pathlib import Path
from typing import Dict, NamedTuple, Optional, Sequence

from scan2cad_jrd.database.ingest import IngestConfig, ModelInput, discover_models, source_input
from scan2cad_jrd.database.prepare import prepare_source
from scan2cad_jrd.database.procedural import generator_version
from scan2cad_jrd.database.report import BuildReport, ModelOutcome, report_path
from scan2cad_jrd.database.store import DatabaseWriter, SourceDatabase
from scan2cad_jrd.errors import DependencyError, PathLike, StageError
from scan2cad_jrd.structures.cad_source import CADSource

log = logging.getLogger(__name__)


class BuildResult(NamedTuple):
    """database : the opened result; report : what happened to every model (also written as JSON)."""

    database: SourceDatabase
    report: BuildReport


def build_from_inputs(
    models: Sequence[ModelInput],
    out: PathLike,
    *,
    config: IngestConfig = IngestConfig(),
    fmt: str = "sources",
    extra_config: Optional[Dict] = None,
) -> BuildResult:
    """Prepare and store ``models``; writes ``out`` and its report (:func:`report.report_path`).

    Raises StageError when no model is usable (the report is still written).
    """
    out = Path(out)
    t0 = time.perf_counter()
    build_config = {"format": fmt, "ingest": config.to_json(), **(extra_config or {})}
    report = BuildReport(database=str(out), format=fmt, config=build_config)
    try:
        with DatabaseWriter(out, build_config) as writer:
            for k, m in enumerate(models):
                outcome = ModelOutcome(m.model_id, "skipped", m.category, None if m.path is None else str(m.path))
                report.models.append(outcome)
                try:
                    parts = m.load()
                    record = prepare_source(
                        parts, source_id=m.model_id, category=m.category, config=config, meta=m.meta,
                        stated_symmetry=m.symmetry_plane, path=m.path,
                    )
                except DependencyError:
                    raise
                except Exception as e:  # one bad model must not stop the build; the reason goes in the report
                    outcome.reason = f"{type(e).__name__}: {e}"
                    log.warning("skipped model %r: %s", m.model_id, outcome.reason)
                    continue
                writer.add(record)
                outcome.status, outcome.n_parts, outcome.decisions = "ok", record.source.n_parts, record.decisions
                log.debug("[%d/%d] %s: %d parts, %d contacts", k + 1, len(models), m.model_id,
                          record.source.n_parts, len(record.source.contacts))
            if report.n_ok == 0:
                raise StageError("database build", f"none of the {len(models)} model(s) is usable; see {report_path(out)}")
    except StageError:
        report.seconds = time.perf_counter() - t0
        report.write(report_path(out))
        raise
    report.checksum = writer.checksum
    report.seconds = time.perf_counter() - t0
    report.write(report_path(out))
    log.info("built %s: %d sources, %d skipped, %.1f s", out, report.n_ok, len(report.skipped), report.seconds)
    return BuildResult(SourceDatabase.open(out), report)


def build_database(
    source: PathLike,
    out: PathLike,
    *,
    fmt: str = "auto",
    config: IngestConfig = IngestConfig(),
    categories: Optional[Sequence[str]] = None,
    n_per_category: int = 100,
) -> BuildResult:
    """Build a database from ``source`` ("procedural" or a folder/file; see :mod:`.ingest` for the
    layouts) into ``out`` (HDF5) with the report JSON beside it."""
    fmt, models = discover_models(source, fmt, config, categories=categories, n_per_category=n_per_category)
    extra: Dict = {"source": str(source)}
    if fmt == "procedural":
        extra.update({"categories": list(categories) if categories else None, "n_per_category": n_per_category,
                      "generator_version": generator_version()})
    log.info("building %s from %s (%s layout, %d models)", out, source, fmt, len(models))
    return build_from_inputs(models, out, config=config, fmt=fmt, extra_config=extra)


def build_from_sources(
    sources: Sequence[CADSource], out: PathLike, *, config: IngestConfig = IngestConfig()
) -> BuildResult:
    """Build a database from in-memory CADSources (their parts are re-prepared with ``config``)."""
    return build_from_inputs([source_input(s) for s in sources], out, config=config, fmt="sources")
