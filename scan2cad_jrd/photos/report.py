"""RegistrationReport: what happened when a photo folder was reconstructed."""
from __future__ import annotations

from dataclasses import asdict, dataclass, field
from typing import Dict, List, Optional

from scan2cad_jrd.config.loader import config_from_mapping
from scan2cad_jrd.errors import PathLike

#: The timed steps, in pipeline order.
STEPS = ("check", "extract", "match", "map", "filter", "densify", "gravity")
#: The derived counts :meth:`RegistrationReport.to_json` adds to the fields.
DERIVED = ("n_found", "n_used", "n_registered", "registered_fraction", "total_seconds")


@dataclass
class RegistrationReport:
    """Registration and reconstruction figures of one photo folder.

    images_found : names of the image files found (readable or not), sorted.
    images_skipped : name -> reason for each image left out before SfM (unreadable, ...).
    images_registered : names of the images with a recovered pose in the kept model.
    images_failed : names of the used images that were not registered in the kept model.
    n_reconstructions : number of separate models COLMAP produced; the largest is kept.
    other_reconstructions : ``{"images": n, "points": m}`` of each model that was not kept.
    points_sparse : points in the kept model after the track-length / reprojection filter.
    points_sparse_raw : points in the kept model before the filter.
    points_dense : points of the fused dense cloud (0 when not densified).
    mean_reprojection_error : pixels, over the filtered points' observations (0 when none).
    mean_track_length : observations per filtered point (0 when none).
    timings : seconds per step (:data:`STEPS`; steps that did not run are absent).
    camera_model / camera_mode : the COLMAP camera model and sharing mode ("single", "per_image").
    intrinsics : "estimated", "fixed (K.txt)", "fixed (given)" or "from model".
    matcher : "exhaustive" or "sequential" (the resolved choice), "reused" when a model was reused.
    image_sizes : "WxH" -> count of the used images.
    reused_model : the folder of an existing model that was loaded instead of running SfM, or None.
    warnings : human-readable notes (mixed sizes, K for another resolution, few points, ...).
    """

    images_found: List[str] = field(default_factory=list)
    images_skipped: Dict[str, str] = field(default_factory=dict)
    images_registered: List[str] = field(default_factory=list)
    images_failed: List[str] = field(default_factory=list)
    n_reconstructions: int = 0
    other_reconstructions: List[Dict[str, int]] = field(default_factory=list)
    points_sparse: int = 0
    points_sparse_raw: int = 0
    points_dense: int = 0
    mean_reprojection_error: float = 0.0
    mean_track_length: float = 0.0
    timings: Dict[str, float] = field(default_factory=dict)
    camera_model: str = ""
    camera_mode: str = ""
    intrinsics: str = "estimated"
    matcher: str = ""
    image_sizes: Dict[str, int] = field(default_factory=dict)
    reused_model: Optional[str] = None
    warnings: List[str] = field(default_factory=list)

    @property
    def n_found(self) -> int:
        return len(self.images_found)

    @property
    def n_used(self) -> int:
        return len(self.images_found) - len(self.images_skipped)

    @property
    def n_registered(self) -> int:
        return len(self.images_registered)

    @property
    def registered_fraction(self) -> float:
        """Registered / used images (0 when none were used)."""
        return self.n_registered / self.n_used if self.n_used else 0.0

    @property
    def total_seconds(self) -> float:
        return float(sum(self.timings.values()))

    def to_json(self) -> dict:
        """A JSON-serialisable dict (all fields plus the derived counts)."""
        d = asdict(self)
        d["timings"] = {k: round(float(v), 4) for k, v in self.timings.items()}
        d["mean_reprojection_error"] = float(self.mean_reprojection_error)
        d["mean_track_length"] = float(self.mean_track_length)
        d.update(
            n_found=self.n_found,
            n_used=self.n_used,
            n_registered=self.n_registered,
            registered_fraction=round(self.registered_fraction, 4),
            total_seconds=round(self.total_seconds, 4),
        )
        return d

    @classmethod
    def from_json(cls, d: dict, source: Optional[PathLike] = None) -> "RegistrationReport":
        """Inverse of :meth:`to_json` (the derived counts are recomputed), through the strict
        loader: other unknown keys and wrong types are InputError naming ``source``."""
        return config_from_mapping(cls, {k: v for k, v in d.items() if k not in DERIVED}, source)

    def summary(self) -> str:
        """A few human-readable lines."""
        lines = [
            f"registered {self.n_registered}/{self.n_used} images"
            + (f" ({len(self.images_skipped)} skipped as unreadable)" if self.images_skipped else "")
            + f" in {self.n_reconstructions} model(s)"
            + (f"; reused {self.reused_model}" if self.reused_model else ""),
            f"camera {self.camera_model} ({self.camera_mode}, intrinsics {self.intrinsics}), matcher {self.matcher}",
            f"points: {self.points_sparse} sparse (of {self.points_sparse_raw}), {self.points_dense} dense; "
            f"reprojection error {self.mean_reprojection_error:.3f} px, track length {self.mean_track_length:.2f}",
            "time: " + ", ".join(f"{k} {v:.1f}s" for k, v in self.timings.items()) + f" (total {self.total_seconds:.1f}s)",
        ]
        if self.images_failed:
            shown = ", ".join(self.images_failed[:8]) + (" ..." if len(self.images_failed) > 8 else "")
            lines.append(f"not registered: {shown}")
        for name, why in list(self.images_skipped.items())[:8]:
            lines.append(f"skipped {name}: {why}")
        lines.extend(f"warning: {w}" for w in self.warnings)
        return "\n".join(lines)


__all__ = ["RegistrationReport", "STEPS"]
