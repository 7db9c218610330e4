"""Results files (HDF5, format 1, SPEC §4).  The only module that imports h5py.

Layout::

    /                      attrs: format="kinegrasp-results", format_version=1, kinegrasp_version,
                                  created (ISO 8601 UTC), problem_sha256, seed_entropy, command,
                                  + any extra attrs the writer was given
    /problem/yaml          str   the problem as solved (all defaults filled in)
    /problem/urdf          str   the URDF text
    /hand/joint_names      (m,) str;  /hand/finger_links (n,) str
    /hand/contact_points_local (n, 3);  /hand/contact_normals_local (n, 3)
    /solutions/<name>      ranked solutions (row 0 = best), N may be 0
    /restarts/<name>       one row per restart; attr status_names
    /simulation/<name>     optional, ``kinegrasp simulate``: one row per replayed grasp (its
                           /solutions row in ``rank``), the replay's parameters as attrs

Sweeps write one results file per grid point plus an *index* file (:func:`write_index`):
``/columns/<name>`` equal-length columns (the grid values, the point's file, its best
objective, ...), root attrs format="kinegrasp-sweep-index", format_version=1 + the caller's.

Strings are stored as variable-length UTF-8.  ``seed_entropy`` is an integer attribute when it
fits in 64 bits and a decimal string otherwise (``numpy.random.SeedSequence`` entropy is
128-bit); :func:`read_results` returns it as an ``int`` either way.

Every write is atomic: the file is written to ``.<name>.tmp-<pid>-<random>`` beside the target,
flushed and fsynced, then ``os.replace``d onto the target (and the directory fsynced).  A failed
or interrupted write removes the temporary file and leaves an existing target untouched.
"""

from __future__ import annotations

import contextlib
import datetime as _dt
import hashlib
import os
import secrets
from collections.abc import Iterable, Iterator, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, NamedTuple

import h5py
import numpy as np

from . import __version__
from .errors import StoreError

__all__ = [
    "FORMAT",
    "FORMAT_VERSION",
    "INDEX_FORMAT",
    "Index",
    "Results",
    "file_kind",
    "read_index",
    "read_results",
    "read_simulation",
    "write_index",
    "write_results",
    "write_simulation",
]

FORMAT = "kinegrasp-results"
FORMAT_VERSION = 1
INDEX_FORMAT = "kinegrasp-sweep-index"

# Root attributes of every kinegrasp file, and those a results file adds: callers' extra
# attributes may not shadow them.
_HEADER_ATTRS = ("format", "format_version", "kinegrasp_version", "created")
_RESERVED_ATTRS = (*_HEADER_ATTRS, "problem_sha256", "seed_entropy", "command")
_STR = h5py.string_dtype(encoding="utf-8")


@dataclass(frozen=True)
class Results:
    """A results file, read back.

    joint_names: (m,) independent joints in vector order.  finger_links: (n,).
    contact_points_local, contact_normals_local: shape (n, 3) [m] / unit, in the link frames.
    solutions: name -> array, ranked, first dimension N (may be 0); see SPEC §4.
    restarts: name -> array, one row per restart (``message`` is a str array).
    attrs: every root attribute (format, format_version, created, problem_sha256, ...).
    """

    path: str
    problem_yaml: str
    urdf_text: str
    joint_names: tuple[str, ...]
    finger_links: tuple[str, ...]
    contact_points_local: np.ndarray
    contact_normals_local: np.ndarray
    solutions: dict[str, np.ndarray]
    restarts: dict[str, np.ndarray]
    status_names: tuple[str, ...]
    seed_entropy: int
    command: str
    attrs: dict[str, Any] = field(default_factory=dict)

    @property
    def n_solutions(self) -> int:
        obj = self.solutions.get("objective")
        return 0 if obj is None else int(obj.shape[0])

    def require(self, names: Iterable[str], finite_at: int | None = None) -> None:
        """Raise StoreError unless every /solutions dataset in ``names`` is present (their
        shapes were checked on reading) and, with ``finite_at``, finite in that row (gamma's
        unused entries are NaN by design: it is not to be named here)."""
        problems = [f"{self.path}: /solutions/{name}: expected it in a {FORMAT} file, got "
                    f"nothing" for name in names if name not in self.solutions]
        if not problems and finite_at is not None:
            problems = [f"{self.path}: /solutions/{name}[{finite_at}]: expected finite values, "
                        f"got {_nonfinite(self.solutions[name][finite_at])}" for name in names
                        if not np.all(np.isfinite(np.asarray(self.solutions[name][finite_at],
                                                             dtype=float)))]
        if problems:
            raise StoreError(problems)


# The /solutions datasets (SPEC §4), each's shape after its first dimension N: "m" the
# hand's joints, "n" its fingers.
SOLUTION_SHAPES: dict[str, tuple] = {
    "objective": (), "max_violation": (), "restart": (), "q_touch": ("m",), "q_grasp": ("m",),
    "q_ref": ("m",), "palm_pose": (4, 4), "gamma": ("n", 2), "contact_points": ("n", 3),
    "contact_normals": ("n", 3), "fingertip_points_grasp": ("n", 3),
    "contact_wrenches": ("n", 6), "joint_torques": ("m",),
    "friction_usage": ("n",), "stability": (),  # (files before format 1's robustness: absent)
}


def _nonfinite(values) -> str:
    a = np.asarray(values, dtype=float)
    return "NaN" if np.any(np.isnan(a)) else "inf"


def _solution_shape_problems(path: Path, solutions: Mapping[str, np.ndarray], m: int,
                             n: int) -> list[str]:
    """One line per /solutions dataset whose shape is not (N, *SOLUTION_SHAPES[name])."""
    N = next((np.shape(solutions[k])[0] for k in ("objective", *solutions)
              if k in solutions and np.ndim(solutions[k]) > 0), 0)
    sizes = {"m": m, "n": n}
    problems = []
    for name, tail in SOLUTION_SHAPES.items():
        if name not in solutions:
            continue
        want = (N, *(sizes.get(d, d) for d in tail))
        got = np.shape(solutions[name])
        if got != want:
            problems.append(f"{path}: /solutions/{name}: expected shape {want} (N = {N} "
                            f"solutions, m = {m} joints, n = {n} fingers), got {got}")
    return problems


class Index(NamedTuple):
    """A sweep index: equal-length columns (name -> shape (P, ...)) and the root attrs."""

    columns: dict[str, np.ndarray]
    attrs: dict[str, Any]


# --------------------------------------------------------------------------------------------
# Atomic writing


def _fsync_dir(directory: Path) -> None:
    try:
        fd = os.open(directory, os.O_RDONLY)
    except OSError:  # e.g. platforms without directory handles
        return
    try:
        os.fsync(fd)
    except OSError:
        pass
    finally:
        os.close(fd)


def _file_target(path: str | Path) -> Path:
    """``path`` as a file target whose folder exists (created if needed); raises StoreError."""
    target = Path(path)
    try:
        target.parent.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise StoreError(f"{target}: expected a writable location, got {exc.strerror} "
                         f"creating {target.parent}") from None
    if target.is_dir():
        raise StoreError(f"{target}: expected a file path, got a directory")
    return target


def check_writable(path: str | Path) -> None:
    """Fail early (before a long solve) if a results file could not be written at ``path``.

    Creates the parent folder if needed and writes and removes a probe file there; an existing
    file at ``path`` is left untouched.  Raises StoreError.
    """
    target = _file_target(path)
    probe = target.parent / f".{target.name}.probe-{os.getpid()}-{secrets.token_hex(4)}"
    try:
        probe.write_bytes(b"")
        probe.unlink()
    except OSError as exc:
        raise StoreError(f"{target}: expected a writable location, got {exc.strerror}") from None


@contextlib.contextmanager
def _atomic_h5(path: str | Path) -> Iterator[h5py.File]:
    """Yield an open HDF5 file that becomes ``path`` only if the block completes."""
    target = _file_target(path)
    tmp = target.parent / f".{target.name}.tmp-{os.getpid()}-{secrets.token_hex(4)}"
    h5 = None
    try:
        try:
            h5 = h5py.File(tmp, "w")
        except OSError as exc:
            raise StoreError(f"{target}: expected a writable location, got {exc}") from None
        yield h5
        h5.flush()
        h5.close()
        h5 = None
        fd = os.open(tmp, os.O_RDONLY)
        try:
            os.fsync(fd)
        finally:
            os.close(fd)
        os.replace(tmp, target)
        _fsync_dir(target.parent)
    except BaseException as exc:
        if h5 is not None:
            with contextlib.suppress(Exception):
                h5.close()
        with contextlib.suppress(FileNotFoundError):
            os.unlink(tmp)
        if isinstance(exc, OSError) and not isinstance(exc, StoreError):
            raise StoreError(f"{target}: could not write the file: {exc}") from exc
        raise


def _is_str_array(a: np.ndarray) -> bool:
    return a.dtype.kind in ("U", "S", "O")


def _write_array(group: h5py.Group, name: str, value: Any) -> None:
    """One dataset; str (or arrays of str) as variable-length UTF-8."""
    if isinstance(value, str):
        group.create_dataset(name, data=value, dtype=_STR)
        return
    a = np.asarray(value)
    if _is_str_array(a):
        flat = [x.decode() if isinstance(x, bytes) else str(x) for x in a.ravel()]
        group.create_dataset(name, data=np.array(flat, dtype=object).reshape(a.shape),
                             dtype=_STR)
    else:
        group.create_dataset(name, data=a)


def _read_array(ds: h5py.Dataset) -> Any:
    if h5py.check_string_dtype(ds.dtype) is not None:
        if ds.shape == ():
            return ds.asstr()[()]
        data = ds.asstr()[...]
        return np.array(data.tolist(), dtype=str).reshape(ds.shape) if data.size else \
            np.zeros(ds.shape, dtype=str)
    return ds[()]


def _attr_value(value: Any) -> Any:
    if isinstance(value, str):
        return value
    if isinstance(value, (bool, np.bool_)):
        return np.bool_(value)
    if isinstance(value, (list, tuple, np.ndarray)):
        a = np.asarray(value)
        if _is_str_array(a):
            return np.array([str(x) for x in a.ravel()], dtype=_STR).reshape(a.shape)
        return a
    if value is None:
        raise ValueError("HDF5 attributes cannot be None")
    return value


def _attr_out(value: Any) -> Any:
    if isinstance(value, bytes):
        return value.decode()
    if isinstance(value, np.ndarray):
        if value.dtype.kind in ("O", "S"):
            return np.array([x.decode() if isinstance(x, bytes) else str(x) for x in
                             value.ravel()], dtype=str).reshape(value.shape)
        return value
    if isinstance(value, np.generic):
        return value.item()
    return value


def _seed_attr(entropy: int) -> Any:
    entropy = int(entropy)
    if -(2**63) <= entropy < 2**63:
        return np.int64(entropy)
    if 0 <= entropy < 2**64:
        return np.uint64(entropy)
    return str(entropy)


def _now_utc() -> str:
    return _dt.datetime.now(_dt.UTC).strftime("%Y-%m-%dT%H:%M:%SZ")


# --------------------------------------------------------------------------------------------
# Results files


def _check_extra_attrs(attrs: Mapping, reserved) -> None:
    clash = sorted(set(attrs) & set(reserved))
    if clash:
        raise ValueError(f"attrs may not set the format's own attributes: {', '.join(clash)}")


def _write_header(f: h5py.File, fmt: str, own: Mapping, extra: Mapping) -> None:
    """Root attributes every kinegrasp file has, then the format's ``own`` and the caller's
    ``extra`` ones (already checked not to clash)."""
    f.attrs["format"] = fmt
    f.attrs["format_version"] = np.int64(FORMAT_VERSION)
    f.attrs["kinegrasp_version"] = __version__
    f.attrs["created"] = _now_utc()
    for key, value in own.items():
        f.attrs[key] = value
    for key, value in extra.items():
        f.attrs[key] = _attr_value(value)


def write_results(
    path: str | Path,
    *,
    problem_yaml: str,
    urdf_text: str,
    joint_names: Sequence[str],
    finger_links: Sequence[str],
    contact_points_local: np.ndarray,
    contact_normals_local: np.ndarray,
    solutions: Mapping[str, np.ndarray],
    restarts: Mapping[str, np.ndarray],
    status_names: Sequence[str],
    seed_entropy: int,
    command: str,
    attrs: Mapping[str, object] = {},
    shapes: Mapping[str, np.ndarray] | None = None,
) -> None:
    """Write a results file atomically (SPEC §4, format 1).

    shapes: hand.geometry's collision shapes (docs/volumes.md), written as
        ``/hand/shape_<name>``: link (s,) str, finger (s,) int (-1 palm), kind (s,) str,
        a, b (s, 3) [m] in the link frame, radius (s,) [m], fingertip (s,) bool; None: none.

    contact_points_local, contact_normals_local: shape (n, 3).
    solutions: name -> array with first dimension N (N may be 0; give the trailing shape,
        e.g. ``np.empty((0, m))``).  restarts: name -> array with first dimension R
        (``message``: str).  attrs: extra root attributes (must not shadow the format's own).
    Raises :class:`StoreError` if the file cannot be written; an existing file is then kept.
    """
    _check_extra_attrs(attrs, _RESERVED_ATTRS)
    with _atomic_h5(path) as f:
        _write_header(f, FORMAT, {
            "problem_sha256": hashlib.sha256(problem_yaml.encode("utf-8")).hexdigest(),
            "seed_entropy": _seed_attr(seed_entropy),
            "command": command,
        }, attrs)

        problem = f.create_group("problem")
        _write_array(problem, "yaml", problem_yaml)
        _write_array(problem, "urdf", urdf_text)

        hand = f.create_group("hand")
        _write_array(hand, "joint_names", np.array(list(joint_names), dtype=object))
        _write_array(hand, "finger_links", np.array(list(finger_links), dtype=object))
        _write_array(hand, "contact_points_local",
                     np.asarray(contact_points_local, dtype=np.float64).reshape(-1, 3))
        _write_array(hand, "contact_normals_local",
                     np.asarray(contact_normals_local, dtype=np.float64).reshape(-1, 3))
        for name, value in (shapes or {}).items():
            _write_array(hand, f"shape_{name}", value)

        sols = f.create_group("solutions", track_order=True)
        for name, value in solutions.items():
            _write_array(sols, name, value)

        rs = f.create_group("restarts", track_order=True)
        rs.attrs["status_names"] = _attr_value(list(status_names)) if status_names else \
            np.array([], dtype=_STR)
        for name, value in restarts.items():
            _write_array(rs, name, value)


def _open_ours(path: str | Path, fmt: str) -> h5py.File:
    p = Path(path)
    if not p.exists():
        raise StoreError(f"{p}: expected an existing {fmt} file, got no such file")
    if p.is_dir():
        raise StoreError(f"{p}: expected a {fmt} file, got a directory")
    try:
        ok = h5py.is_hdf5(p)
    except OSError as exc:
        raise StoreError(f"{p}: expected a readable {fmt} file, got {exc}") from None
    if not ok:
        raise StoreError(f"{p}: expected a {fmt} file (HDF5), got a file that is not HDF5")
    try:
        f = h5py.File(p, "r")
    except OSError as exc:
        raise StoreError(f"{p}: expected a readable {fmt} file, got {exc}") from None
    got_fmt = _attr_out(f.attrs.get("format"))
    version = _attr_out(f.attrs.get("format_version"))
    if got_fmt != fmt:
        f.close()
        shown = "no format attribute" if got_fmt is None else f"format '{got_fmt}'"
        raise StoreError(f"{p}: expected a {fmt} file (root attribute format='{fmt}'), "
                         f"got an HDF5 file with {shown}")
    if isinstance(version, bool) or not isinstance(version, int) or version != FORMAT_VERSION:
        f.close()
        raise StoreError(f"{p}: expected {fmt} format_version {FORMAT_VERSION} (the only one "
                         f"this version of kinegrasp reads), got {version!r}")
    return f


def file_kind(path: str | Path) -> str:
    """What a file holds, from its root attribute ``format``: ``"results"``, ``"sweep-index"``,
    or ``"unknown"`` (missing, not HDF5, another format).  Never raises; the matching reader
    reports what is wrong with an ``"unknown"`` file."""
    try:
        if not h5py.is_hdf5(path):
            return "unknown"
        with h5py.File(path, "r") as f:
            fmt = _attr_out(f.attrs.get("format"))
    except (OSError, ValueError):
        return "unknown"
    return {FORMAT: "results", INDEX_FORMAT: "sweep-index"}.get(fmt, "unknown")


def read_results(path: str | Path) -> Results:
    """Read a results file.  Raises :class:`StoreError` if it is not a format-1 results file."""
    p = Path(path)
    with _open_ours(p, FORMAT) as f:
        missing = [name for name in ("problem/yaml", "problem/urdf", "hand/joint_names",
                                     "hand/finger_links", "hand/contact_points_local",
                                     "hand/contact_normals_local", "solutions", "restarts")
                   if name not in f]
        if missing:
            raise StoreError([f"{p}: /{name}: expected it in a {FORMAT} file, got nothing"
                              for name in missing])
        attrs = {k: _attr_out(v) for k, v in f.attrs.items()}
        joint_names = tuple(str(x) for x in np.atleast_1d(_read_array(f["hand/joint_names"])))
        finger_links = tuple(str(x) for x in np.atleast_1d(_read_array(f["hand/finger_links"])))
        solutions = {k: _read_array(ds) for k, ds in f["solutions"].items()}
        problems = _solution_shape_problems(p, solutions, len(joint_names), len(finger_links))
        if problems:
            raise StoreError(problems)
        entropy = attrs.get("seed_entropy", 0)
        status_names = _attr_out(f["restarts"].attrs.get("status_names", np.array([], str)))
        return Results(
            path=str(p),
            problem_yaml=_read_array(f["problem/yaml"]),
            urdf_text=_read_array(f["problem/urdf"]),
            joint_names=joint_names,
            finger_links=finger_links,
            contact_points_local=_read_array(f["hand/contact_points_local"]),
            contact_normals_local=_read_array(f["hand/contact_normals_local"]),
            solutions=solutions,
            restarts={k: _read_array(ds) for k, ds in f["restarts"].items()},
            status_names=tuple(str(x) for x in np.atleast_1d(status_names)),
            seed_entropy=int(entropy),
            command=str(attrs.get("command", "")),
            attrs=attrs,
        )


# --------------------------------------------------------------------------------------------
# Sweep index


def write_index(path: str | Path, columns: Mapping[str, np.ndarray],
                attrs: Mapping[str, object] = {}) -> None:
    """Write a sweep index atomically: equal-length columns, shape (P, ...) each."""
    lengths = {name: np.shape(np.asarray(col))[0] if np.ndim(col) else None
               for name, col in columns.items()}
    if any(n is None for n in lengths.values()) or len(set(lengths.values())) > 1:
        raise ValueError(f"index columns must be arrays of equal length, got {lengths}")
    if any("/" in name for name in columns):
        raise ValueError("index column names may not contain '/'")
    _check_extra_attrs(attrs, _HEADER_ATTRS)
    with _atomic_h5(path) as f:
        _write_header(f, INDEX_FORMAT, {}, attrs)
        group = f.create_group("columns", track_order=True)
        group.attrs["order"] = _attr_value(list(columns)) if columns else \
            np.array([], dtype=_STR)
        for name, col in columns.items():
            _write_array(group, name, col)


def read_index(path: str | Path) -> Index:
    """Read a sweep index (columns in their written order).  Raises :class:`StoreError`."""
    p = Path(path)
    with _open_ours(p, INDEX_FORMAT) as f:
        if "columns" not in f:
            raise StoreError(f"{p}: /columns: expected it in a {INDEX_FORMAT} file, got nothing")
        group = f["columns"]
        order = [str(x) for x in np.atleast_1d(_attr_out(group.attrs.get("order", [])))]
        order += [k for k in group if k not in order]
        columns = {k: _read_array(group[k]) for k in order if k in group}
        return Index(columns=columns, attrs={k: _attr_out(v) for k, v in f.attrs.items()})


# --------------------------------------------------------------------------------------------
# Physics replay (kinegrasp simulate)


def write_simulation(source: str | Path, path: str | Path, columns: Mapping[str, Any],
                     attrs: Mapping[str, object], keep_rows: Sequence[int] | None = None) -> None:
    """Write ``source`` (a results file) to ``path`` with a ``/simulation`` group, atomically.

    ``path`` may be ``source`` itself.  columns: name -> array (or str array), one row per
    replayed grasp; attrs: the replay's parameters.  An existing /simulation group is replaced.
    keep_rows: when given, only these /solutions rows are kept, in this order (``--keep-held``);
    the /simulation rows must then be those same grasps, and its ``rank`` column is renumbered
    to their new rows.  Raises :class:`StoreError`.
    """
    src = Path(source)
    with _open_ours(src, FORMAT) as f_in, _atomic_h5(path) as f:
        for key, value in f_in.attrs.items():
            f.attrs[key] = value
        for name in f_in:
            if name == "simulation" or (name == "solutions" and keep_rows is not None):
                continue
            f_in.copy(f_in[name], f, name=name)
        if keep_rows is not None:
            rows = np.asarray(list(keep_rows), dtype=np.int64)
            sols = f.create_group("solutions", track_order=True)
            for name, ds in f_in["solutions"].items():
                _write_array(sols, name, np.asarray(_read_array(ds))[rows])
        group = f.create_group("simulation", track_order=True)
        for key, value in attrs.items():
            group.attrs[key] = _attr_value(value)
        for name, value in columns.items():
            if keep_rows is not None and name == "rank":
                value = np.arange(len(keep_rows), dtype=np.int64)
            _write_array(group, name, value)


def read_simulation(path: str | Path) -> tuple[dict[str, Any], dict[str, Any]] | None:
    """The ``/simulation`` group of a results file as (columns, attrs), or None without one.
    Raises :class:`StoreError` if the file is not a results file."""
    with _open_ours(Path(path), FORMAT) as f:
        if "simulation" not in f:
            return None
        group = f["simulation"]
        return ({k: _read_array(ds) for k, ds in group.items()},
                {k: _attr_out(v) for k, v in group.attrs.items()})
