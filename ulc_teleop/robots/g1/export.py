"""Write the generated model files: ``g1.xml`` (MJCF) and ``g1.urdf``."""

from __future__ import annotations

from pathlib import Path

from ulc_teleop.robots.g1.mjcf import build_spec
from ulc_teleop.robots.g1.urdf import build_urdf


def export_model(directory: Path, collision: str = "full") -> list[Path]:
    directory.mkdir(parents=True, exist_ok=True)
    mjcf, urdf = directory / "g1.xml", directory / "g1.urdf"
    spec = build_spec(collision)
    spec.compile()
    mjcf.write_text(spec.to_xml())
    urdf.write_text(build_urdf())
    return [mjcf, urdf]
