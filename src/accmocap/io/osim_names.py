"""Name mapping between an accmocap model and an OpenSim model (``docs/exports.md``).

A mapping file is TOML::

    # accmocap model 'arm' -> OpenSim model arm26.osim
    [coordinates]                 # accmocap DOF -> OpenSim coordinate
    shoulder_1 = "r_shoulder_elev"
    elbow_1 = { name = "r_elbow_flex", sign = -1 }   # the OpenSim axis points the other way
    [bodies]                      # accmocap segment -> OpenSim body (OpenSense column <body>_imu)
    upper_arm = "r_humerus"
    forearm = "r_ulna_radius_hand"

``sign`` (+1 or -1, default +1) multiplies the angle (and leaves its sd as it is).  A body
``""`` leaves that segment out of OpenSense orientation files.  DOFs and
segments the file does not name keep accmocap's names; the writers warn and list them.
"""

from __future__ import annotations

import tomllib
from dataclasses import dataclass, field
from pathlib import Path

from ..errors import InputFileError, ModelError

__all__ = ["OsimNames", "read_osim_names"]


@dataclass(frozen=True)
class OsimNames:
    """``coordinates``: DOF -> (OpenSim coordinate, sign); ``bodies``: segment -> OpenSim body."""

    coordinates: dict[str, tuple[str, float]] = field(default_factory=dict)
    bodies: dict[str, str] = field(default_factory=dict)
    source: str = "<memory>"

    def coordinate(self, dof: str) -> tuple[str, float]:
        return self.coordinates.get(dof, (dof, 1.0))

    def body(self, segment: str) -> str:
        return self.bodies.get(segment, segment)

    def check_against(self, dof_names: list[str] | None = None, segments: list[str] | None = None) -> None:
        """Raise :class:`ModelError` if the file names a DOF or segment the model lacks (a typo)."""
        for what, names, have in (("coordinates", self.coordinates, dof_names),
                                  ("bodies", self.bodies, segments)):
            if have is None:
                continue
            unknown = [k for k in names if k not in have]
            if unknown:
                raise ModelError(f"{self.source}: [{what}] names {', '.join(unknown)}, which the model does not "
                                 f"have (it has {', '.join(have)})")
        targets = [n for n, _ in self.coordinates.values()]
        dup = sorted({n for n in targets if targets.count(n) > 1})
        if dup:
            raise ModelError(f"{self.source}: [coordinates] maps several DOFs to {', '.join(dup)}; "
                             "each OpenSim coordinate can take one column")


def read_osim_names(path: str | Path) -> OsimNames:
    """Read a mapping file (module docstring); errors name the file and the entry."""
    p = Path(path)
    try:
        data = tomllib.loads(p.read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise InputFileError(f"mapping file '{p}' does not exist") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise InputFileError(f"cannot read mapping file '{p}': {exc}") from None
    except tomllib.TOMLDecodeError as exc:
        raise ModelError(f"{p}: not valid TOML: {exc}") from None
    unknown = [k for k in data if k not in ("coordinates", "bodies", "osim_model", "description")]
    if unknown:
        raise ModelError(f"{p}: unknown table(s) {', '.join(unknown)}; a mapping file has [coordinates] and [bodies]")
    coords: dict[str, tuple[str, float]] = {}
    for dof, v in dict(data.get("coordinates", {})).items():
        if isinstance(v, str):
            coords[dof] = (v, 1.0)
        elif isinstance(v, dict) and isinstance(v.get("name"), str) and v.get("sign", 1) in (1, -1) \
                and set(v) <= {"name", "sign"}:
            coords[dof] = (v["name"], float(v.get("sign", 1)))
        else:
            raise ModelError(f"{p}: [coordinates] {dof} = {v!r}: give an OpenSim coordinate name, "
                             f'e.g. {dof} = "r_elbow_flex", or {{ name = "r_elbow_flex", sign = -1 }}')
    bodies: dict[str, str] = {}
    for seg, v in dict(data.get("bodies", {})).items():
        if not isinstance(v, str):
            raise ModelError(f'{p}: [bodies] {seg} = {v!r}: give an OpenSim body name, e.g. {seg} = "r_humerus"')
        bodies[seg] = v
    names = OsimNames(coords, bodies, str(p))
    names.check_against()   # duplicate targets
    return names
