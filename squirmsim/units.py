"""The units a scene states (``[units] length = "µm", time = "s"``), for labels and printouts.

squirmsim computes in whatever consistent units the scene uses; these names are only
carried into the output file (the resolved scene) and printed beside numbers. A scene
without them prints bare numbers ("in scene units").
"""

from __future__ import annotations

from dataclasses import dataclass

try:  # Python >= 3.11
    import tomllib
except ImportError:  # pragma: no cover
    import tomli as tomllib


@dataclass(frozen=True)
class Units:
    length: str = ""
    time: str = ""

    @classmethod
    def from_scene_text(cls, text: str) -> Units:
        try:
            u = tomllib.loads(text or "").get("units", {})
        except (tomllib.TOMLDecodeError, AttributeError):
            return cls()
        if not isinstance(u, dict):
            return cls()
        return cls(str(u.get("length", "") or ""), str(u.get("time", "") or ""))

    @property
    def stated(self) -> bool:
        return bool(self.length or self.time)

    def of(self, kind: str) -> str:
        """Unit of a kind of quantity: length, area, time, diffusivity, rate, velocity."""
        L, T = self.length, self.time
        return {
            "length": L,
            "area": f"{L}²" if L else "",
            "time": T,
            "diffusivity": f"{L}²/{T}" if L and T else "",
            "rate": f"1/{T}" if T else "",
            "velocity": f"{L}/{T}" if L and T else "",
        }[kind]

    def label(self, name: str, kind: str) -> str:
        """Axis label: "Δt (s)", or "Δt (scene units)" when the scene states none."""
        u = self.of(kind)
        return f"{name} ({u})" if u else f"{name} (scene units)"

    def value(self, x: float, kind: str, fmt: str = ".4g") -> str:
        """A number with its unit: "21.9 µm²/s", or "21.9 (scene units)"."""
        u = self.of(kind)
        return f"{x:{fmt}} {u}" if u else f"{x:{fmt}} (scene units)"

    def per(self, kind: str = "time") -> str:
        """ " /s" for rates: "3.2/s", or "3.2 per time unit"."""
        u = self.of(kind)
        return f"/{u}" if u else " per time unit"
