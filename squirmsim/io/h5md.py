"""H5MD 1.1 trajectories (layout: docs/architecture.md, "H5MD trajectory layout").

Crash safety. The file is written with ``libver="latest"`` in SWMR mode, and every frame
(field snapshot, batch of observables) is written in two flushed phases: ``value`` and
``time``, then ``step``, the commit mark. Under SWMR a resize reaches the file at once and
the data at the next flush, so a writer killed at any moment leaves, per time series, a
``step`` of length n or n + 1 whose last entry may be the fill value -1, and ``value`` and
``time`` of length n or n + 1; the complete entries are the first n. Readers take the
minimum length and drop a trailing step of -1 (``Trajectory`` does, and so does
``TrajectoryWriter.open_append``, which cuts the file back to complete frames).

HDF5 marks a file open in SWMR mode as "open for writing" in its superblock, and after a
crash that mark stays: plain ``h5py.File(path, "r")`` (and so MDAnalysis) refuses the file,
SWMR read (``swmr=True``, which ``open_h5`` uses for a file so marked) works, and
``clear_open_flags`` removes the mark as ``h5clear -s`` does.

Damaged files. `open_h5` is the package's one way to open a file for reading (the reader,
``info``, ``analyze``, ``resume``). A SWMR reader retries a metadata block whose checksum
fails, sleeping 1 ns, 2 ns, 4 ns, ... between tries, 100 tries by default: on a file cut
short (an interrupted copy, a full disk) the block past the end reads as zeros forever and
the reader sleeps for ~2^100 ns, inside one C call that Ctrl-C cannot interrupt. So a file
closed cleanly is opened without SWMR (HDF5 then refuses a short file at once and tries a
bad checksum once), SWMR readers get 24 tries (~17 ms of sleeping), and anything that is not
a readable trajectory raises `NotReadable`, whose text is the one line to show.

Details of the layout that the architecture document leaves open or that MDAnalysis forces:

* ``/particles/<s>/box/edges`` is a time-dependent element ``{step, time, value (T, 3)}``
  (allowed by H5MD 1.1), not a fixed (3,) dataset: MDAnalysis's H5MDReader reads
  ``box/edges/value[frame]`` and fails on a fixed one. Within a species, ``step`` and
  ``time`` are one pair of datasets hard-linked into position, image, velocity,
  orientation and box/edges (elements sampled together).
* ``/particles/<s>/species`` is H5MD's species element, an (N_s,) int32 dataset of the
  species index, and carries the attributes (radius, swim_speed, ...) of the layout.
* ``/particles`` tracks creation order. With several species its first group (the one
  MDAnalysis reads) is ``/particles/all``: every particle in the engine's order, its
  ``position``, ``image`` and ``velocity`` values HDF5 virtual datasets over the species'
  own (no data stored twice), ``step``/``time`` and ``box`` hard links to the first
  species', and the attribute ``view_of`` (the species, in order) that tells readers it is
  a view, not a species. With one species the first group is that species.
* ``/observables/dt`` holds the frame interval (output.every x time.dt) at every frame,
  its ``step``/``time`` linked to the frames': MDAnalysis takes its ``dt`` from there.

Additions: ``/particles/<s>/radius`` (N_s,) float64 (a per-particle array that the XDMF
file uses for glyph scaling) and ``/parameters`` attrs ``box``.
"""

from __future__ import annotations

import math
import os
import re
import struct
from collections.abc import Iterator, Sequence
from contextlib import contextmanager
from dataclasses import dataclass, field
from typing import Any, NamedTuple

import h5py
import numpy as np

from squirmsim import __version__

try:  # Python >= 3.11
    import tomllib
except ImportError:  # pragma: no cover
    import tomli as tomllib

ELEMENTS = ("position", "image", "velocity", "orientation")
_DTYPES = {"position": "f8", "image": "i4", "velocity": "f8", "orientation": "f8"}
_NAME = re.compile(r"[A-Za-z0-9_.-]+\Z")
_CHUNK_BYTES = 1 << 18
ALL = "all"  # the all-particles view of a multi-species file (not a species name)
_VIEW_ELEMENTS = ("position", "image", "velocity")


@dataclass
class SpeciesInfo:
    name: str
    count: int
    radius: float
    swimming: bool
    attrs: dict[str, Any] = field(default_factory=dict)  # swim_speed, beta, rigid, flow, ...

    @classmethod
    def from_scene(cls, sp) -> SpeciesInfo:
        """From a ``squirmsim.scene_types.Species``."""
        attrs = dict(swim_speed=sp.swim_speed, beta=sp.beta, rigid=sp.rigid, flow=sp.flow)
        return cls(sp.name, sp.count, sp.radius, sp.swims, attrs)


class NotReadable(OSError):
    """Not a readable squirmsim trajectory: not an HDF5 file, another program's HDF5 file,
    or a damaged one (cut short, zeroed). ``str()`` is one line naming the file, the
    problem and what to do."""


class WriteFailed(OSError):
    """Writing a frame failed (disk full, file size limit, I/O error): the frames committed
    before it stay readable; the message says which and how to go on."""


class Series(NamedTuple):
    steps: np.ndarray
    times: np.ndarray
    values: np.ndarray


class Chunk(NamedTuple):
    start: int  # index of the chunk's first frame
    steps: np.ndarray
    times: np.ndarray
    data: np.ndarray


# ----------------------------------------------------------------------------- helpers


def _box3(box) -> np.ndarray:
    b = np.broadcast_to(np.asarray(box, dtype=np.float64), (3,)).copy()
    if not np.all(b > 0):
        raise ValueError(f"box edges must be positive, got {b}")
    return b


def _chunk_frames(row_shape, dtype) -> int:
    row = int(np.prod(row_shape, dtype=np.int64)) * np.dtype(dtype).itemsize
    return int(min(1024, max(1, _CHUNK_BYTES // max(row, 1))))


def _new_series(g: h5py.Group, row_shape, dtype, step=None, time=None, frames_per_chunk=None) -> h5py.Group:
    """A time-dependent H5MD element; ``step``/``time`` given are hard-linked, not copied."""
    if step is None:
        # fill values mark entries whose data never reached the disk
        kw = dict(shape=(0,), maxshape=(None,), chunks=(1024,))
        step = g.create_dataset("step", dtype="i8", fillvalue=-1, **kw)
        time = g.create_dataset("time", dtype="f8", fillvalue=np.nan, **kw)
    else:
        g["step"], g["time"] = step, time
    row_shape = tuple(row_shape)
    g.create_dataset(
        "value",
        (0, *row_shape),
        dtype,
        maxshape=(None, *row_shape),
        chunks=(frames_per_chunk or _chunk_frames(row_shape, dtype), *row_shape),
    )
    return g


def _append(ds: h5py.Dataset, index: int, row) -> None:
    ds.resize(index + 1, axis=0)
    ds[index] = row


def _series_len(g: h5py.Group) -> int:
    """Number of complete entries of a time series (see the module docstring)."""
    n = min(g["step"].shape[0], g["time"].shape[0], g["value"].shape[0])
    while n and g["step"][n - 1] < 0:
        n -= 1
    return n


def _walk_series(g: h5py.Group) -> Iterator[h5py.Group]:
    for key in g:
        obj = g[key]
        if isinstance(obj, h5py.Group):
            if "value" in obj and "step" in obj:
                yield obj
            else:
                yield from _walk_series(obj)


def _is_view(g) -> bool:
    return "view_of" in g.attrs


def _species_groups(f: h5py.File) -> list[tuple[str, h5py.Group]]:
    """The species groups of /particles (the all-particles view left out)."""
    return [(k, g) for k, g in f["particles"].items() if not _is_view(g)]


def _all_series(f: h5py.File) -> list[h5py.Group]:
    tops = [f[top] for top in ("fields", "observables") if top in f]
    return _particle_series(f) + [s for top in tops for s in _walk_series(top)]


def _particle_series(f: h5py.File) -> list[h5py.Group]:
    return [s for _, g in _species_groups(f) for s in _walk_series(g)]


def _dataset_paths(g: h5py.Group, prefix: str = "") -> Iterator[str]:
    """Every dataset path, hard links included (h5py's visititems lists each object once)."""
    for key, obj in g.items():
        if isinstance(obj, h5py.Group):
            yield from _dataset_paths(obj, f"{prefix}{key}/")
        else:
            yield prefix + key


def _attr(v):
    if isinstance(v, bytes):
        return v.decode()
    if isinstance(v, np.generic):
        return v.item()
    if isinstance(v, np.ndarray):
        return v.tolist()
    return v


def _read_species(f: h5py.File) -> list[SpeciesInfo]:
    out = []
    for name, g in _species_groups(f):
        a = {k: _attr(v) for k, v in g["species"].attrs.items()}
        index = a.pop("index", len(out))
        radius, swimming = float(a.pop("radius")), bool(a.pop("swimming", "orientation" in g))
        out.append((index, SpeciesInfo(name, g["position/value"].shape[1], radius, swimming, a)))
    return [s for _, s in sorted(out, key=lambda t: t[0])]


def _read_box(f: h5py.File) -> np.ndarray:
    if "parameters" in f and "box" in f["parameters"].attrs:
        return np.asarray(f["parameters"].attrs["box"], dtype=np.float64)
    edges = _species_groups(f)[0][1]["box/edges"]  # H5MD files of other writers
    return np.asarray(edges[()] if isinstance(edges, h5py.Dataset) else edges["value"][0], float)


def _lookup3(data: bytes) -> int:
    """Bob Jenkins' lookup3 hashlittle (initval 0): HDF5's metadata checksum."""
    M = 0xFFFFFFFF

    def rot(x, k):
        return ((x << k) | (x >> (32 - k))) & M

    n = len(data)
    v = [(0xDEADBEEF + n) & M] * 3  # a, b, c
    if n == 0:
        return v[2]
    data += b"\0" * (-n % 12)
    nblocks = len(data) // 12
    for block in range(nblocks):
        v = [(x + w) & M for x, w in zip(v, struct.unpack_from("<3I", data, 12 * block))]
        if block == nblocks - 1:
            break
        for i, r in enumerate((4, 6, 8, 16, 19, 4)):  # mix(a, b, c)
            x, y, z = i % 3, (i + 1) % 3, (i + 2) % 3
            v[x] = ((v[x] - v[z]) & M) ^ rot(v[z], r)
            v[z] = (v[z] + v[y]) & M
    for i, r in enumerate((14, 11, 25, 16, 4, 14, 24)):  # final(a, b, c)
        x, z = (2 + i) % 3, (1 + i) % 3
        v[x] = ((v[x] ^ v[z]) - rot(v[z], r)) & M
    return v[2]


def _superblock(path) -> tuple[bytes, int]:
    """(bytes up to the checksum, checksum) of a version-2/3 superblock at offset 0."""
    with open(path, "rb") as fh:
        head = fh.read(12)
        if head[:8] != b"\x89HDF\r\n\x1a\n":
            raise OSError(f"{path}: not an HDF5 file with its superblock at offset 0")
        if head[8] < 2:
            return head, -1  # version 0/1 superblocks carry no open-for-write flags
        size = 12 + 4 * head[9]
        fh.seek(0)
        raw = fh.read(size + 4)
    return raw[:size], struct.unpack_from("<I", raw, size)[0]


def is_open_for_write(path) -> bool:
    """True while a writer holds the file, or after one died without closing it."""
    sb, _ = _superblock(path)
    return len(sb) > 12 and sb[11] != 0


def clear_open_flags(path) -> bool:
    """Remove the "open for writing" mark a killed writer leaves (``h5clear -s -i 0``).

    Also raises the superblock's end-of-allocation address to the file size: a killed
    writer may have written chunks past the last address it recorded, which a later
    (non-SWMR) open would otherwise reject as "addr overflow"; and the other way round, a
    file shorter than its recorded end (writes refused by a full disk) is padded to it. Only for a file whose
    writer is known to be dead: a live SWMR writer does not lock the file, so this cannot
    check. Returns whether anything was changed.
    """
    sb, checksum = _superblock(path)
    if len(sb) <= 12 or sb[11] == 0:
        return False
    if _lookup3(sb) != checksum:
        raise OSError(f"{path}: superblock checksum mismatch, not touching the file")
    o = sb[9]  # size of file addresses
    fmt = {4: "<I", 8: "<Q"}[o]
    at = 12 + 2 * o  # after the base and superblock-extension addresses
    stored, size = struct.unpack_from(fmt, sb, at)[0], os.path.getsize(path)
    eoa = max(stored, size)
    sb = sb[:11] + b"\0" + sb[12:at] + struct.pack(fmt, eoa) + sb[at + o :]
    with open(path, "r+b") as fh:
        if stored > size:
            # the writer died with space allocated that never reached the disk (the disk
            # filled up mid-frame): HDF5 refuses such a "truncated" file, so the missing
            # tail is restored as zeros; only the uncommitted frame ever pointed there
            fh.truncate(stored)
        fh.write(sb + struct.pack("<I", _lookup3(sb)))
    return True


# ----------------------------------------------------------------------------- writer


class TrajectoryWriter:
    """Writes one H5MD file; see the module docstring for crash safety.

    ``mode="x"`` (default) refuses an existing file, ``mode="w"`` replaces it.
    ``observables``: names (scalar float64) or {name: dtype} created now; others are
    created on their first write, which briefly leaves SWMR mode (a kill during that
    reopen is not covered by the crash guarantee), so declare the known ones here.
    ``field_shape`` is the full simulation grid (nx, ny, nz); ``grid_spacing`` defaults to
    box / field_shape; grid point (i, j, k) lies at ``grid_origin + (i, j, k) * spacing``.
    ``parameters``: more attributes of /parameters (squirmsim's runs: what "auto" resolved
    to, `squirmsim.run.resolved_parameters`).
    """

    def __init__(
        self,
        path,
        *,
        box,
        species: Sequence[SpeciesInfo],
        scene_toml: str,
        author: str = "squirmsim user",
        field_shape=None,
        field_stride: int = 1,
        grid_spacing=None,
        grid_origin=(0.0, 0.0, 0.0),
        observables=(),
        mode: str = "x",
        swmr: bool = True,
        parameters: dict | None = None,
    ):
        if mode not in ("w", "x"):
            raise ValueError(f"mode must be 'w' or 'x', got {mode!r}")
        species = list(species)
        names = [s.name for s in species]
        if not species or len(set(names)) != len(names) or not all(_NAME.match(n) for n in names):
            raise ValueError(f"species names must be unique and match [A-Za-z0-9_.-]+: {names}")
        box = _box3(box)
        f = h5py.File(path, mode, libver="latest")
        try:
            _create_layout(
                f,
                box,
                species,
                scene_toml,
                author,
                field_shape,
                field_stride,
                grid_spacing,
                grid_origin,
                observables,
                parameters,
            )
            f.flush()
        except BaseException:
            f.close()
            os.unlink(path)
            raise
        self._swmr = swmr
        self._attach(f)

    @classmethod
    def open_append(
        cls, path, *, recover: bool = False, swmr: bool = True, keep_through: int | None = None
    ) -> TrajectoryWriter:
        """Reopen for appending; frames left incomplete by a crash are dropped.

        A file whose writer was killed is still marked open: ``recover=True`` (the caller
        asserts that writer is dead) clears the mark, otherwise this raises OSError.
        ``keep_through``: also drop every entry with a later step (as `truncate_after`),
        in the same short stretch outside SWMR mode that the repair needs anyway.
        """
        if is_open_for_write(path):
            if not recover:
                raise OSError(
                    f"{path} is marked open for writing (writer running, or killed: pass recover=True if it is dead)"
                )
            clear_open_flags(path)
        self = cls.__new__(cls)
        self._swmr = swmr
        f = h5py.File(path, "a", libver="latest")
        _repair(f)
        if keep_through is not None:
            _cut(f, keep_through)
        self._attach(f)
        return self

    # -- state bound to the open file (rebuilt after every reopen)

    def _attach(self, f: h5py.File) -> None:
        self._f = f
        self.path = getattr(self, "_moved", None) or f.filename
        self._failed = getattr(self, "_failed", None)
        self.species = _read_species(f)
        self.box = _read_box(f)
        self._n_total = sum(s.count for s in self.species)
        self._slices, start = {}, 0
        for s in self.species:
            self._slices[s.name] = slice(start, start + s.count)
            start += s.count
        self._frames = min((_series_len(g) for g in _particle_series(f)), default=0)
        g0 = f["particles"][self.species[0].name]["position"]
        self._last_step = int(g0["step"][self._frames - 1]) if self._frames else None
        self._field = f["fields/velocity"] if "fields/velocity" in f else None
        self._obs = {g.name[len("/observables/") :]: g for g in _walk_series(f["observables"])}
        self._obs_len = {k: _series_len(g) for k, g in self._obs.items()}
        self._obs_last = {k: int(g["step"][n - 1]) for k, g in self._obs.items() if (n := self._obs_len[k])}
        self._pending = []  # observables waiting for the next commit
        if self._swmr and not f.swmr_mode:
            f.swmr_mode = True  # from here on no object may be created or shrunk

    @contextmanager
    def _structural(self):
        """SWMR forbids creating and shrinking objects: leave SWMR mode around the change."""
        self.flush()
        if self._f.swmr_mode:
            path = self.path
            self._f.close()
            self._f = h5py.File(path, "a", libver="latest")
        try:
            yield self._f
        finally:
            self._f.flush()
            self._attach(self._f)

    def moved(self, path) -> None:
        """The open file was renamed to ``path`` (reopens go there)."""
        self._moved = self.path = os.fspath(path)

    def _commit(self, entries) -> None:
        """Append entries (series group, index, step, time, [(value dataset, row), ...]).

        ``step`` is the commit mark: it is written only once values and times are on disk.
        (Under SWMR a resize reaches the file at once, the data at the next flush.)
        A failed write (disk full, RLIMIT_FSIZE, I/O error) raises `WriteFailed`; the
        entries committed before stay complete, the failed one has no step and is dropped
        by readers and by `open_append`.
        """
        if self._failed:
            raise WriteFailed(self._failed)
        try:
            self._commit_entries(entries)
        except (OSError, RuntimeError) as e:  # h5py raises RuntimeError from a failed flush
            step = entries[0][2] if entries else "?"
            self._failed = (
                f"{self.path}: writing the frame of step {step} failed ({_reason(e)}); "
                f"the {self._frames} frames before it are complete and readable. "
                f"Free space, then `squirmsim resume {self.path}`"
            )
            raise WriteFailed(self._failed) from None

    def _commit_entries(self, entries) -> None:
        entries = entries + [(self._obs[k], i, st, t, [(self._obs[k]["value"], v)]) for k, i, st, t, v in self._pending]
        self._pending = []
        for g, i, _, time, rows in entries:
            for ds, row in rows:
                _append(ds, i, row)
            _append(g["time"], i, float(time))
        self._f.flush()
        for g, i, step, _, _ in entries:
            _append(g["step"], i, int(step))
        self._f.flush()

    # -- writing

    def write_frame(self, step: int, time: float, positions, images, velocities, orientations=None) -> None:
        """Global (N, 3) arrays in species order; orientation rows of passive species unused."""
        arrays = {"position": positions, "image": images, "velocity": velocities, "orientation": orientations}
        if orientations is None:
            if any(s.swimming for s in self.species):
                raise ValueError("orientations are required: the trajectory has swimming species")
            del arrays["orientation"]
        for k, a in arrays.items():
            arrays[k] = a = np.asarray(a, dtype=_DTYPES[k])
            if a.shape != (self._n_total, 3):
                raise ValueError(f"{k}: expected shape {(self._n_total, 3)}, got {a.shape}")
        step = int(step)
        if self._last_step is not None and step <= self._last_step:
            raise ValueError(f"step {step} is not after the last stored step {self._last_step}")
        n, entries = self._frames, []
        for s in self.species:
            g, sl = self._f["particles"][s.name], self._slices[s.name]
            rows = [(g["box/edges/value"], self.box)]
            rows += [(g[el]["value"], arrays[el][sl]) for el in ELEMENTS if el in g]
            entries.append((g["position"], n, step, time, rows))  # step/time shared by hard links
        dt = self._obs.get("dt")
        if dt is not None and "frame_interval" in dt.attrs:  # its step/time are the frames'
            entries.append((dt, n, step, time, [(dt["value"], float(dt.attrs["frame_interval"]))]))
        self._commit(entries)
        self._frames, self._last_step = n + 1, step

    def write_field(self, step: int, time: float, u) -> None:
        """Velocity field (3, nx, ny, nz) on the full grid; stored subsampled, float32."""
        if self._field is None:
            raise ValueError("this trajectory was created without field_shape")
        g = self._field
        full = (3, *g.attrs["grid_shape"])
        u = np.asarray(u)
        if u.shape != full:
            raise ValueError(f"field: expected shape {full}, got {u.shape}")
        s = int(g.attrs["stride"])
        n = _series_len(g)
        if n and step <= g["step"][n - 1]:
            raise ValueError(f"field step {step} is not after the last stored field step")
        self._commit([(g, n, step, time, [(g["value"], u[:, ::s, ::s, ::s].astype(np.float32))])])

    def write_observable(self, name: str, step: int, time: float, value) -> None:
        """Append to /observables/<name>; committed with the next frame, field or flush()."""
        value = np.asarray(value)
        if name not in self._obs:
            if not _NAME.match(name):
                raise ValueError(f"observable name must match [A-Za-z0-9_.-]+: {name!r}")
            dtype = np.int64 if value.dtype.kind in "iub" else np.float64
            with self._structural() as f:
                _new_series(f["observables"].create_group(name), value.shape, dtype)
        if step < self._obs_last.get(name, step):
            raise ValueError(f"observable {name}: step {step} is before the last stored step")
        self._pending.append((name, self._obs_len[name], step, time, value))
        self._obs_len[name] += 1
        self._obs_last[name] = step

    def truncate_after(self, step: int) -> None:
        """Drop every entry (frames, fields, observables) with step > ``step``."""
        with self._structural() as f:
            _cut(f, step)

    @property
    def n_frames(self) -> int:
        return self._frames

    @property
    def last_step(self) -> int | None:
        return self._last_step

    def flush(self) -> None:
        if self._pending:
            self._commit([])
        else:
            self._f.flush()

    def close(self) -> None:
        if self._f.id.valid:
            if self._failed:
                # Nothing more can reach the file, and HDF5 cannot close a file whose
                # flush failed (closing retries the flush and may crash): leave it as a
                # killed writer would, its committed frames intact; the caller exits.
                return
            self.flush()
            self._f.close()

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()


def _reason(e: OSError) -> str:
    import errno

    text, code = str(e), getattr(e, "errno", None)
    if code in (errno.ENOSPC, errno.EDQUOT) or "No space" in text or "errno = 28" in text:
        return "disk full"
    if code == errno.EFBIG or "File too large" in text:
        return "file size limit reached"
    return f"I/O error: {text.splitlines()[0] if text else type(e).__name__}"


def _create_layout(
    f, box, species, scene_toml, author, field_shape, field_stride, grid_spacing, grid_origin, observables, parameters
) -> None:
    h = f.create_group("h5md")
    h.attrs["version"] = np.array([1, 1], dtype=np.int32)
    h.create_group("author").attrs["name"] = author
    c = h.create_group("creator")
    c.attrs["name"], c.attrs["version"] = "squirmsim", __version__
    p = f.create_group("parameters")
    p.attrs["squirmsim_version"], p.attrs["box"] = __version__, box
    for k, v in (parameters or {}).items():  # what the run resolved (integrator, method, grid)
        p.attrs[k] = v
    p.create_dataset("scene", data=scene_toml, dtype=h5py.string_dtype("utf-8"))
    # MDAnalysis reads the first group of /particles: the all-particles view, or the species
    parts = f.create_group("particles", track_order=True)
    view = parts.create_group(ALL) if len(species) > 1 else None
    for i, s in enumerate(species):
        g = parts.create_group(s.name)
        pos = _new_series(g.create_group("position"), (s.count, 3), "f8")
        step, time = pos["step"], pos["time"]
        b = g.create_group("box")
        b.attrs["dimension"] = np.int32(3)
        b.attrs["boundary"] = np.array(_boundary(scene_toml), dtype="S8")
        _new_series(b.create_group("edges"), (3,), "f8", step, time)
        for el in ("image", "velocity") + (("orientation",) if s.swimming else ()):
            _new_series(g.create_group(el), (s.count, 3), _DTYPES[el], step, time)
        sp = g.create_dataset("species", data=np.full(s.count, i, dtype=np.int32))
        for k, v in {**s.attrs, "radius": float(s.radius), "swimming": bool(s.swimming), "index": i}.items():
            sp.attrs[k] = v
        g.create_dataset("radius", data=np.full(s.count, float(s.radius)))
    if view is not None:
        _create_view(f, view, species)
    obs = f.create_group("observables")
    interval = _frame_interval(scene_toml)
    if interval is not None:  # MDAnalysis's dt (it reads observables into ts.data)
        first = parts[species[0].name]["position"]
        g = _new_series(obs.create_group("dt"), (), "f8", first["step"], first["time"])
        g.attrs["frame_interval"] = interval
    if not isinstance(observables, dict):
        observables = dict.fromkeys(observables, np.float64)
    for name, dtype in observables.items():
        if not _NAME.match(name):
            raise ValueError(f"observable name must match [A-Za-z0-9_.-]+: {name!r}")
        _new_series(obs.create_group(name), (), dtype)
    if field_shape is not None:
        shape = tuple(int(n) for n in np.broadcast_to(field_shape, (3,)))
        stride = int(field_stride)
        if stride < 1:
            raise ValueError("field_stride must be >= 1")
        stored = tuple(math.ceil(n / stride) for n in shape)
        h_grid = (
            box / shape if grid_spacing is None else np.broadcast_to(np.asarray(grid_spacing, dtype=np.float64), (3,))
        )
        v = f.create_group("fields").create_group("velocity")
        _new_series(v, (3, *stored), "f4", frames_per_chunk=1)
        v.attrs["stride"] = np.int32(stride)
        v.attrs["grid_spacing"] = np.asarray(h_grid, dtype=np.float64)
        v.attrs["grid_shape"] = np.asarray(shape, dtype=np.int64)
        v.attrs["origin"] = np.asarray(grid_origin, dtype=np.float64)


def _boundary(scene_toml: str) -> list[bytes]:
    """H5MD's box boundary per axis: "none" across a film (walls = "stress-free"), where
    positions do not wrap."""
    try:
        walls = tomllib.loads(scene_toml).get("domain", {}).get("walls", "periodic")
    except (tomllib.TOMLDecodeError, AttributeError):
        walls = "periodic"
    return [b"periodic", b"periodic", b"none" if walls == "stress-free" else b"periodic"]


def _frame_interval(scene_toml: str) -> float | None:
    """output.every x time.dt of a resolved scene, or None (not a squirmsim scene)."""
    try:
        d = tomllib.loads(scene_toml)
        return float(d["time"]["dt"]) * int(d["output"]["every"])
    except (tomllib.TOMLDecodeError, KeyError, TypeError, ValueError):
        return None


def _create_view(f: h5py.File, view: h5py.Group, species) -> None:
    """/particles/all: virtual datasets over the species' values (unlimited in time, so
    they grow with them), step/time and box hard-linked from the first species."""
    U = h5py.h5s.UNLIMITED
    first = f["particles"][species[0].name]
    view.attrs["view_of"] = np.array([s.name.encode() for s in species])
    view["box"] = first["box"]
    N = sum(s.count for s in species)
    for el in _VIEW_ELEMENTS:
        g = view.create_group(el)
        g["step"], g["time"] = first["position/step"], first["position/time"]
        dtype = np.dtype(_DTYPES[el])
        dcpl = h5py.h5p.create(h5py.h5p.DATASET_CREATE)
        dcpl.set_fill_value(np.array(np.nan if dtype.kind == "f" else 0, dtype=dtype))
        vspace = h5py.h5s.create_simple((0, N, 3), (U, N, 3))
        start = 0
        for s in species:
            src = h5py.h5s.create_simple((0, s.count, 3), (U, s.count, 3))
            src.select_hyperslab((0, 0, 0), (U, 1, 1), block=(1, s.count, 3))
            vspace.select_hyperslab((0, start, 0), (U, 1, 1), block=(1, s.count, 3))
            dcpl.set_virtual(vspace, b".", f"/particles/{s.name}/{el}/value".encode(), src)
            start += s.count
        h5py.h5d.create(g.id, b"value", h5py.h5t.py_create(dtype), vspace, dcpl=dcpl).close()


def _cut(f: h5py.File, step: int) -> None:
    """Drop every entry (frames, fields, observables) with a step after ``step``."""
    for g in _all_series(f):
        keep = int(np.searchsorted(g["step"][: _series_len(g)], step, side="right"))
        for k in ("value", "step", "time"):
            if g[k].shape[0] > keep:
                g[k].resize(keep, axis=0)
    f.flush()


def _repair(f: h5py.File) -> None:
    """Cut every series to its complete entries and all species to a common frame count."""
    parts = {g.name for g in _particle_series(f)}
    frames = min((_series_len(f[g]) for g in parts), default=0)
    for g in _all_series(f):
        n = frames if g.name in parts else _series_len(g)
        for k in ("value", "step", "time"):
            if g[k].shape[0] > n:
                g[k].resize(n, axis=0)
    f.flush()


def estimate_size(
    species: Sequence[SpeciesInfo],
    frames: int,
    scene_toml: str = "",
    field_shape=None,
    field_stride: int = 1,
    field_frames: int = 0,
) -> int:
    """Bytes of a trajectory of ``frames`` frames as this writer lays it out.

    HDF5 allocates whole chunks: a dataset of n frames takes ceil(n / chunk) chunks of
    ``chunk`` rows (see `_chunk_frames`), so a short run's file is mostly the first chunk
    of each dataset. Metadata: a fixed part plus a few KiB per object (measured against
    files written here, tests/test_h5md.py)."""

    def series(row_shape, dtype, n, per_chunk=None):
        rows = per_chunk or _chunk_frames(row_shape, dtype)
        row = int(np.prod(row_shape, dtype=np.int64)) * np.dtype(dtype).itemsize
        return math.ceil(n / rows) * rows * row if n else 0

    total, objects = 0, 0
    for s in species:
        shared = series((), "i8", frames, 1024) + series((), "f8", frames, 1024)  # step, time
        total += shared + series((3,), "f8", frames)  # box/edges
        for el in ELEMENTS:
            if el != "orientation" or s.swimming:
                total += series((s.count, 3), _DTYPES[el], frames)
                objects += 1
        total += s.count * (4 + 8)  # species index and radius
        objects += 8
    if len(species) > 1:
        objects += 6  # the all-particles view (virtual: metadata only)
    if _frame_interval(scene_toml) is not None:
        total += series((), "f8", frames, 1024)
        objects += 1
    if field_shape is not None and field_frames:
        stored = [math.ceil(int(n) / int(field_stride)) for n in np.broadcast_to(field_shape, (3,))]
        total += series((3, *stored), "f4", field_frames, 1) + 2 * series((), "f8", field_frames, 1024)
        objects += 3
    return int(total + 4 * 1024 + 1536 * objects + len(scene_toml.encode()))


# ----------------------------------------------------------------------------- reader


_SIGNATURE = b"\x89HDF\r\n\x1a\n"
SWMR_READ_ATTEMPTS = 24  # tries of a metadata block that fails its checksum (HDF5: 100)
_LIB: list = []


def _hdf5_library():
    """ctypes handle of the HDF5 library h5py itself loaded (None where it cannot be found):
    h5py does not expose H5Pset_metadata_read_attempts."""
    if not _LIB:
        import ctypes

        lib = None
        try:
            with open("/proc/self/maps") as fh:  # libhdf5.so.N, libhdf5_serial.so.N, h5py's bundled copy
                names = {ln.split()[-1] for ln in fh if "/libhdf5" in ln}
            paths = sorted(
                p
                for p in names
                if ".so" in (n := os.path.basename(p))
                and n.startswith("libhdf5")
                and not any(x in n for x in ("_hl", "cpp", "fortran"))
            )
            if paths:
                lib = ctypes.CDLL(paths[0])
                lib.H5Pset_metadata_read_attempts.argtypes = [ctypes.c_int64, ctypes.c_uint]
                lib.H5Pset_metadata_read_attempts.restype = ctypes.c_int
        except (OSError, AttributeError):
            lib = None
        _LIB.append(lib)
    return _LIB[0]


def _open_swmr(path, attempts: int = SWMR_READ_ATTEMPTS) -> h5py.File:
    """SWMR read with a bounded number of metadata read attempts."""
    fapl = h5py.h5p.create(h5py.h5p.FILE_ACCESS)
    lib = _hdf5_library()
    if lib is not None:
        lib.H5Pset_metadata_read_attempts(fapl.id, attempts)
    flags = h5py.h5f.ACC_RDONLY | h5py.h5f.ACC_SWMR_READ
    return h5py.File(h5py.h5f.open(os.fsencode(path), flags, fapl=fapl))


def _end_address(sb: bytes) -> int | None:
    """The end-of-file address a version-2/3 superblock records (None for older ones)."""
    if len(sb) <= 12:
        return None
    o = sb[9]
    return struct.unpack_from({4: "<I", 8: "<Q"}[o], sb, 12 + 2 * o)[0]


def _frames_within(path, size: int) -> tuple[int, int] | None:
    """(frames whose every chunk lies within the first ``size`` bytes, frames recorded) of
    a file cut short; None where its index cannot be read either."""
    try:
        f = _open_swmr(path, attempts=1)
    except Exception:
        return None
    try:
        with f:
            within, recorded = None, None
            for g in _particle_series(f):
                n = min(g[k].shape[0] for k in ("step", "time", "value"))
                recorded = n if recorded is None else min(recorded, n)
                for k in ("step", "time", "value"):
                    ds = g[k]
                    rows = ds.chunks[0]
                    for c in range(math.ceil(n / rows)):
                        info = ds.id.get_chunk_info_by_coord((c * rows,) + (0,) * (ds.ndim - 1))
                        if info.byte_offset is None or info.byte_offset + info.size > size:
                            n = c * rows
                            break
                within = n if within is None else min(within, n)
            return (within, recorded) if within is not None else None
    except Exception:
        return None


_WHAT_TO_DO = "copy it again from its source, or run it again (`squirmsim run SCENE -o {path} --overwrite`)"


def _damaged(path, why: str, frames: str = "") -> NotReadable:
    return NotReadable(f"{path}: damaged ({why}){frames}; {_WHAT_TO_DO.format(path=path)}")


def _cut_short(path, size: int, end: int) -> str:
    return f"cut short: {size} of its {end} bytes, as an interrupted copy or a full disk leaves it"


def _short_of(path) -> tuple[int, int] | None:
    """(size, recorded end) of a file shorter than the end its superblock records, else None."""
    try:
        size, end = os.path.getsize(path), _end_address(_superblock(path)[0])
    except (OSError, struct.error):
        return None
    return (size, end) if end is not None and size < end else None


def is_cut_short(path) -> bool:
    """Shorter than its superblock's recorded end: an interrupted copy, a full disk. (For a
    file its writer closed this is damage; a run killed by a full disk leaves one too, whose
    committed frames stay readable and which `TrajectoryWriter.open_append` repairs.)"""
    return _short_of(path) is not None


def _unreadable(path) -> NotReadable:
    """A file HDF5 opened but could not read: cut short (a copy of a live file), or not."""
    short = _short_of(path)
    return _damaged(path, _cut_short(path, *short) if short else "HDF5 cannot read its metadata")


def open_h5(path) -> h5py.File:
    """The one way squirmsim opens an HDF5 file for reading (see "Damaged files" above).

    Checked before HDF5 sees the file: that it is a non-empty HDF5 file and, when its writer
    closed it, no shorter than the end its superblock records. A file marked open for
    writing (a live run, or a killed one) is opened in SWMR mode, with bounded retries; an
    OSError of that open (a writer killed outside SWMR mode) is left to the caller, who may
    clear the mark. Everything else that fails raises `NotReadable`.
    """
    path = os.fspath(path)
    try:
        size = os.path.getsize(path)
        with open(path, "rb") as fh:
            head = fh.read(len(_SIGNATURE))
    except OSError as e:
        raise NotReadable(f"{path}: {e.strerror or e}") from None
    if size == 0:
        raise NotReadable(f"{path}: not an HDF5 file (it is empty)")
    if head != _SIGNATURE:
        raise NotReadable(f"{path}: not an HDF5 file")
    try:
        sb, checksum = _superblock(path)
    except (OSError, struct.error):
        raise _damaged(path, "its superblock is cut short") from None
    end = _end_address(sb)
    if end is not None and _lookup3(sb) != checksum:
        raise _damaged(path, "its superblock fails its checksum")
    if end is not None and sb[11] != 0:  # marked open for writing: a live run, or a killed one
        return _open_swmr(path)
    if end is not None and size < end:
        got = _frames_within(path, size)
        frames = "; its frame index was in the part that is lost"
        if got is not None:
            within, recorded = got
            frames = f"; {within} of its {recorded} frames are readable" if within else "; no frame is readable"
        raise _damaged(path, _cut_short(path, size, end), frames)
    try:
        return h5py.File(path, "r")
    except OSError as e:
        if "lock" in str(e).lower():
            msg = f"{path}: locked by another program that is writing it; try again when it is done"
            raise NotReadable(msg) from None
        raise _damaged(path, "HDF5 cannot read its metadata") from None


def _check_layout(f: h5py.File, path) -> None:
    """A squirmsim (H5MD) trajectory, or `NotReadable` saying what is missing."""
    for group in ("h5md", "particles"):
        if not isinstance(f.get(group), h5py.Group):
            if is_cut_short(path):  # the lookup failed on the damage: not another program's file
                raise _unreadable(path)
            raise NotReadable(f"{path}: not a squirmsim trajectory (no /{group} group)")
    if not any("position" in g for _, g in _species_groups(f)):
        raise NotReadable(f"{path}: not a squirmsim trajectory (no particle positions under /particles)")


def _check_steps(f: h5py.File, path, frames: int) -> None:
    """Steps and times of complete frames must increase: a zeroed or garbled index (a
    damaged disk block, a zero-filled tail) is refused, not read as data."""
    for name, g in _species_groups(f):
        steps, times = g["position/step"][:frames], g["position/time"][:frames]
        bad = ~((np.diff(steps) > 0) & (np.diff(times) > 0))
        if frames and (steps[0] < 0 or not np.isfinite(times[0])):
            bad = np.r_[True, bad]
        elif bad.any():
            bad = np.r_[False, bad]
        if bad.any():
            k = int(np.argmax(bad))
            raise _damaged(
                path,
                f"species {name}: the step and time index of its frames is zeroed or garbled from frame {k} of "
                f"{frames}",
                f"; at most {k} frame{'s are' if k > 1 else ' is'} readable" if k else "",
            )


def _read_rows(ds: h5py.Dataset, frames, n: int) -> np.ndarray:
    """``ds[frames]`` restricted to the first n rows; frames: int, slice or index sequence."""
    if isinstance(frames, slice) and (frames.step or 1) > 0:
        return ds[slice(*frames.indices(n))]
    idx = np.arange(n)[frames]
    if idx.ndim == 0:
        return ds[int(idx)]
    if idx.size == 0:
        return np.empty((0, *ds.shape[1:]), ds.dtype)
    uniq, inverse = np.unique(idx, return_inverse=True)  # h5py needs increasing indices
    return ds[uniq][inverse]


class FieldSeries:
    """Stored snapshots of one field: ``fs[i]`` -> (3, nx', ny', nz') float32."""

    def __init__(self, g: h5py.Group):
        self._g = g
        self.n_frames = _series_len(g)
        self.steps = g["step"][: self.n_frames]
        self.times = g["time"][: self.n_frames]
        self.stride = int(g.attrs["stride"])
        self.grid_spacing = np.asarray(g.attrs["grid_spacing"])  # of the simulation grid
        self.grid_shape = tuple(int(n) for n in g.attrs["grid_shape"])
        self.spacing = self.grid_spacing * self.stride  # of the stored points
        self.origin = np.asarray(g.attrs["origin"])
        self.shape = tuple(g["value"].shape[1:])

    def __len__(self):
        return self.n_frames

    def __getitem__(self, frames):
        return _read_rows(self._g["value"], frames, self.n_frames)


class Trajectory:
    """Read access to a squirmsim H5MD file (also one being written, or left by a crash)."""

    def __init__(self, path):
        self.path = os.fspath(path)
        self._f = f = open_h5(self.path)
        try:
            _check_layout(f, self.path)
            self.species = _read_species(f)
            self._by_name = {s.name: s for s in self.species}
            self.box = _read_box(f)
            scene = f["parameters/scene"][()] if "parameters/scene" in f else ""
            self.scene_toml = scene.decode() if isinstance(scene, bytes) else str(scene)
            # /parameters attrs: squirmsim_version, box and what the run resolved "auto" to
            # (integrator, method, grid; files of older versions lack those)
            self.parameters = {k: _attr(v) for k, v in f["parameters"].attrs.items()} if "parameters" in f else {}
            self._frames = min((_series_len(g) for g in _particle_series(f)), default=0)
            _check_steps(f, self.path, self._frames)
        except BaseException as e:
            f.close()
            if isinstance(e, KeyError):  # another writer's H5MD file without squirmsim's attributes
                raise NotReadable(f"{self.path}: not a squirmsim trajectory (missing {e})") from None
            if isinstance(e, OSError) and not isinstance(e, NotReadable):  # a block fails its checksum
                raise _unreadable(self.path) from None
            raise

    # -- frames

    def _group(self, name) -> h5py.Group:
        if name not in self._by_name:
            raise KeyError(f"no species {name!r}; have {list(self._by_name)}")
        return self._f["particles"][name]

    def n_frames(self, name: str | None = None) -> int:
        """Complete frames (the same for every species; name only checks it exists)."""
        if name is not None:
            self._group(name)
        return self._frames

    def steps(self, name: str | None = None) -> np.ndarray:
        return self._group(name or self.species[0].name)["position/step"][: self._frames]

    def times(self, name: str | None = None) -> np.ndarray:
        return self._group(name or self.species[0].name)["position/time"][: self._frames]

    def _read(self, name, what, frames) -> np.ndarray:
        if what == "unwrapped":
            images = self._read(name, "image", frames)
            return self._read(name, "position", frames) + images * self.box
        if what not in ELEMENTS:
            raise ValueError(f"what must be one of {ELEMENTS + ('unwrapped',)}, got {what!r}")
        if name is None:  # all species in the engine's global order
            parts = []
            for s in self.species:
                if what in self._group(s.name):
                    parts.append(self._read(s.name, what, frames))
                else:  # orientation of a passive species
                    lead = np.arange(self._frames)[frames].shape
                    parts.append(np.full((*lead, s.count, 3), np.nan))
            return np.concatenate(parts, axis=-2)
        g = self._group(name)
        if what not in g:
            raise KeyError(f"species {name!r} has no {what} (not swimming)")
        return _read_rows(g[what]["value"], frames, self._frames)

    def block(self, name: str, what: str, frames: slice, particles: slice = slice(None)) -> np.ndarray:
        """One species' ``what`` (an element or "unwrapped") for a range of committed frames
        and of particles, read as one hyperslab (the analysis layer streams with this)."""
        start, stop, step = frames.indices(self._frames)
        sel = (slice(start, stop, step), particles)
        if what == "unwrapped":
            g = self._group(name)
            out = np.asarray(g["position/value"][sel], dtype=np.float64)
            if "image" in g:
                out += g["image/value"][sel].astype(np.float64) * self.box
            return out
        g = self._group(name)
        if what not in g:
            raise KeyError(f"species {name!r} has no {what} (not swimming)")
        return np.asarray(g[what]["value"][sel])

    def positions(self, name=None, frames=slice(None)) -> np.ndarray:
        """Wrapped positions in [0, L); name=None: all species concatenated."""
        return self._read(name, "position", frames)

    def images(self, name=None, frames=slice(None)) -> np.ndarray:
        return self._read(name, "image", frames)

    def unwrapped(self, name=None, frames=slice(None)) -> np.ndarray:
        return self._read(name, "unwrapped", frames)

    def velocities(self, name=None, frames=slice(None)) -> np.ndarray:
        return self._read(name, "velocity", frames)

    def orientations(self, name=None, frames=slice(None)) -> np.ndarray:
        """name=None: NaN rows for passive species."""
        return self._read(name, "orientation", frames)

    def iter_chunks(self, name=None, what: str = "position", chunk_frames: int = 64) -> Iterator[Chunk]:
        """Stream ``what`` in blocks of at most ``chunk_frames`` frames (bounded memory)."""
        if chunk_frames < 1:
            raise ValueError("chunk_frames must be >= 1")
        steps, times = self.steps(name), self.times(name)
        for start in range(0, self._frames, chunk_frames):
            sl = slice(start, min(start + chunk_frames, self._frames))
            yield Chunk(start, steps[sl], times[sl], self._read(name, what, sl))

    # -- fields and observables

    def fields(self) -> dict[str, FieldSeries]:
        if "fields" not in self._f:
            return {}
        return {k: FieldSeries(g) for k, g in self._f["fields"].items()}

    @property
    def observables(self) -> dict[str, Series]:
        out = {}
        if "observables" in self._f:
            for g in _walk_series(self._f["observables"]):
                n = _series_len(g)
                name = g.name[len("/observables/") :]
                out[name] = Series(g["step"][:n], g["time"][:n], g["value"][:n])
        return out

    # -- summary

    def summary(self) -> dict:
        steps, times = self.steps(), self.times()
        out = {
            "path": self.path,
            "file_size": os.path.getsize(self.path),
            "open_for_write": is_open_for_write(self.path),  # running, or killed
            "squirmsim_version": self.parameters.get("squirmsim_version"),
            "resolved": {k: self.parameters[k] for k in ("integrator", "method", "grid") if k in self.parameters},
            "box": self.box.tolist(),
            "species": [
                dict(
                    name=s.name,
                    count=s.count,
                    radius=s.radius,
                    swimming=s.swimming,
                    **s.attrs,
                    frames=self._frames,
                    first_step=int(steps[0]) if self._frames else None,
                    last_step=int(steps[-1]) if self._frames else None,
                )
                for s in self.species
            ],
            "n_particles": sum(s.count for s in self.species),
            "frames": self._frames,
            "step_range": [int(steps[0]), int(steps[-1])] if self._frames else None,
            "time_range": [float(times[0]), float(times[-1])] if self._frames else None,
            "fields": {
                k: dict(frames=len(fs), shape=list(fs.shape), stride=fs.stride) for k, fs in self.fields().items()
            },
            "observables": {k: len(v.steps) for k, v in self.observables.items()},
            "datasets": sorted(_dataset_paths(self._f)),
            "scene": None,
        }
        try:
            t = tomllib.loads(self.scene_toml).get("time", {})
            steps_total = t.get("steps")
            if steps_total is None and "duration" in t and "dt" in t:
                steps_total = round(t["duration"] / t["dt"])
            out["scene"] = {"seed": t.get("seed"), "steps": steps_total, "dt": t.get("dt")}
        except (tomllib.TOMLDecodeError, AttributeError):  # not a TOML table: no scene info
            pass
        return out

    def close(self) -> None:
        if self._f.id.valid:
            self._f.close()

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()


def open_trajectory(path, recover: bool = False) -> Trajectory:
    """Open for reading. ``recover``: a file a killed run left marked open outside SWMR
    mode (killed while cutting it back on resume), which no HDF5 reader opens, has that
    mark cleared first, but only when the run's writer lock shows that no live run holds
    it (`squirmsim.io.lock`); the committed frames are then read as from any killed run."""
    try:
        return Trajectory(path)
    except NotReadable:
        raise
    except OSError:  # marked open and no SWMR open accepts it (see `open_h5`)
        if not recover or not is_open_for_write(path):
            raise
        if is_cut_short(path):  # a damaged copy: clearing the mark would pad it, so leave it
            raise _unreadable(path) from None
        from .lock import writer_alive

        if writer_alive(path) is not False:
            raise
        clear_open_flags(path)
        return Trajectory(path)
