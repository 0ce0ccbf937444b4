"""Reader for CCSDS Conjunction Data Messages in KVN form (CCSDS 508.0-B-1)."""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

__all__ = ["CDMError", "CDMObject", "CDM", "read_cdm", "parse_cdm"]

_STATE = ("X", "Y", "Z", "X_DOT", "Y_DOT", "Z_DOT")  # km, km/s
_COV_POS = ("CR_R", "CT_R", "CT_T", "CN_R", "CN_T", "CN_N")  # m^2, RTN lower triangle
_COV_VEL = ("CRDOT_R", "CRDOT_T", "CRDOT_N", "CRDOT_RDOT", "CTDOT_R", "CTDOT_T", "CTDOT_N",
            "CTDOT_RDOT", "CTDOT_TDOT", "CNDOT_R", "CNDOT_T", "CNDOT_N", "CNDOT_RDOT",
            "CNDOT_TDOT", "CNDOT_NDOT")
_REQUIRED_HEADER = ("CCSDS_CDM_VERS", "TCA")
_REQUIRED_OBJECT = ("OBJECT", "OBJECT_DESIGNATOR") + _STATE + _COV_POS


class CDMError(ValueError):
    """A malformed CDM; the message names the file, line and field."""


@dataclass
class CDMObject:
    """One object section: metadata strings and numeric data (as given in the file)."""

    fields: dict[str, str] = field(default_factory=dict)
    numbers: dict[str, float] = field(default_factory=dict)

    @property
    def name(self) -> str:
        return self.fields.get("OBJECT_NAME", "?")

    @property
    def designator(self) -> str:
        return self.fields.get("OBJECT_DESIGNATOR", "?")

    def rtn_cov_6x6(self) -> np.ndarray:
        """RTN position-velocity covariance [6, 6] in m^2, m^2/s, m^2/s^2."""
        C = np.zeros((6, 6))
        names = _COV_POS + _COV_VEL
        idx = [(i, j) for i in range(6) for j in range(i + 1)]
        for (i, j), k in zip(idx, names):
            C[i, j] = C[j, i] = self.numbers.get(k, 0.0)
        return C

    def eci_state_m(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Position (m), velocity (m/s) and the 6x6 covariance rotated from RTN to the
        state's inertial frame (R = r/|r|, N = r x v/|r x v|, T = N x R)."""
        s = np.array([self.numbers[k] for k in _STATE]) * 1e3
        r, v = s[:3], s[3:]
        R = r / np.linalg.norm(r)
        N = np.cross(r, v)
        N /= np.linalg.norm(N)
        T = np.cross(N, R)
        A = np.zeros((6, 6))
        A[:3, :3] = A[3:, 3:] = np.stack([R, T, N])
        return r, v, A.T @ self.rtn_cov_6x6() @ A


@dataclass
class CDM:
    """A parsed CDM: header/relative-metadata fields and the two objects."""

    header: dict[str, str]
    objects: list[CDMObject]
    hbr_m: float | None = None
    path: str = "<string>"

    @property
    def tca(self) -> str:
        return self.header["TCA"]


def _number(value: str, key: str, where: str) -> float:
    try:
        return float(value)
    except ValueError:
        raise CDMError(f"{where}: field {key} has non-numeric value {value!r}") from None


def parse_cdm(text: str, path: str = "<string>") -> CDM:
    """Parse KVN text. Raises CDMError naming the line number and field on bad input."""
    header: dict[str, str] = {}
    objects: list[CDMObject] = []
    hbr: float | None = None
    numeric = set(_STATE + _COV_POS + _COV_VEL)
    for lineno, raw in enumerate(text.splitlines(), 1):
        line = raw.strip()
        where = f"{path}:{lineno}"
        if not line:
            continue
        if line.startswith("COMMENT"):
            body = line[len("COMMENT"):].strip()
            if body.upper().startswith("HBR") and "=" in body:
                hbr = _number(body.split("=", 1)[1].split("[")[0].strip(), "COMMENT HBR", where)
            continue
        if "=" not in line:
            raise CDMError(f"{where}: expected 'KEY = VALUE', got {line!r}")
        key, value = (p.strip() for p in line.split("=", 1))
        if not key or not key.replace("_", "").isalnum():
            raise CDMError(f"{where}: malformed field name {key!r}")
        value = value.split("[")[0].strip()  # drop units
        if key == "OBJECT":
            objects.append(CDMObject())
        if not objects:
            header[key] = value
            continue
        obj = objects[-1]
        obj.fields[key] = value
        if key in numeric:
            obj.numbers[key] = _number(value, key, where)
    end = f"{path}:{len(text.splitlines())}"
    for k in _REQUIRED_HEADER:
        if k not in header:
            raise CDMError(f"{end}: missing header field {k}")
    if len(objects) != 2:
        raise CDMError(f"{end}: expected 2 OBJECT sections, found {len(objects)}")
    for n, obj in enumerate(objects, 1):
        for k in _REQUIRED_OBJECT:
            if k not in obj.fields:
                raise CDMError(f"{end}: object {n} is missing field {k}")
    return CDM(header=header, objects=objects, hbr_m=hbr, path=path)


def read_cdm(path: str | Path) -> CDM:
    """Read and parse a KVN CDM file."""
    p = Path(path)
    return parse_cdm(p.read_text(), str(p))
