"""XDMF 3 description of a squirmsim H5MD file, so that ParaView (Xdmf3 reader) opens it.

One temporal collection; each time (union of frame and field-snapshot times) holds a
spatial collection with the velocity field on a 3DCoRectMesh and, per species, a
Polyvertex grid with attributes ``radius`` and (swimmers) ``orientation``. A block shows
its latest data at or before that time, so the block structure does not change in time.

Axes: XDMF takes the fastest-varying array index as X, and the field is stored
(3, nx, ny, nz) with z fastest. Rather than copy the field transposed, everything here is
described in ParaView axes (X, Y, Z) = squirmsim (z, y, x): particle coordinates and vector
components are permuted the same way, so particles and flow stay consistent (the picture
is the mirror image x <-> z of the simulation; read the axis labels accordingly).

Checked with VTK's XDMF (v2) reader, the one behind ParaView's "Xdmf Reader": field,
particle coordinates, radius and orientation come out as described. The Dimensions written
are the datasets' current shapes: write the XDMF file after the run (again after a resume).
"""

from __future__ import annotations

import os
import xml.etree.ElementTree as ET
from pathlib import Path

import h5py
import numpy as np

from squirmsim.io.h5md import open_h5, open_trajectory

_PERMUTED = (2, 1, 0)  # ParaView X, Y, Z <- squirmsim component z, y, x
_AXES_NOTE = "ParaView axes (X, Y, Z) are squirmsim axes (z, y, x); vectors permuted alike"


def _dims(shape) -> str:
    return " ".join(str(int(n)) for n in shape)


def _number_type(dtype) -> dict:
    dtype = np.dtype(dtype)
    return {"NumberType": "Float" if dtype.kind == "f" else "Int", "Precision": str(dtype.itemsize)}


class _Refs:
    """Builds DataItems pointing into one HDF5 file."""

    def __init__(self, f: h5py.File, h5_ref: str):
        self.f, self.h5_ref = f, h5_ref

    def hdf(self, parent, path):
        ds = self.f[path]
        item = ET.SubElement(parent, "DataItem", Format="HDF", Dimensions=_dims(ds.shape), **_number_type(ds.dtype))
        item.text = f"{self.h5_ref}:{path}"
        return item

    def slab(self, parent, path, start, count):
        hs = ET.SubElement(parent, "DataItem", ItemType="HyperSlab", Type="HyperSlab", Dimensions=_dims(count))
        sel = ET.SubElement(hs, "DataItem", Format="XML", NumberType="Int", Dimensions=f"3 {len(count)}")
        sel.text = f"{_dims(start)}  {_dims([1] * len(count))}  {_dims(count)}"
        self.hdf(hs, path)
        return hs

    def vector(self, parent, path, frame, n_points, component_axis):
        """Interlaced (n, 3) vector from the components along ``component_axis`` of frame."""
        shape = self.f[path].shape
        fn = ET.SubElement(
            parent, "DataItem", ItemType="Function", Function="JOIN($0, $1, $2)", Dimensions=f"{_dims(n_points)} 3"
        )
        for c in _PERMUTED:
            start = [0] * len(shape)
            start[0], start[component_axis] = frame, c
            count = [1] + list(shape[1:])
            count[component_axis] = 1
            self.slab(fn, path, start, count)
        return fn


def write_xdmf(h5_path, xdmf_path=None) -> Path:
    """Write ``xdmf_path`` (default: the H5 path with suffix .xdmf) beside the H5MD file."""
    h5_path = Path(h5_path)
    xdmf_path = Path(xdmf_path) if xdmf_path is not None else h5_path.with_suffix(".xdmf")
    h5_ref = os.path.relpath(h5_path.resolve(), xdmf_path.resolve().parent)
    with open_trajectory(h5_path) as t:
        refs = _Refs(t._f, h5_ref)
        frame_times = t.times()
        fields = t.fields().get("velocity")
        field_times = fields.times if fields is not None else np.empty(0)

        root = ET.Element("Xdmf", Version="3.0")
        domain = ET.SubElement(root, "Domain")
        ET.SubElement(domain, "Information", Name="axes", Value=_AXES_NOTE)
        temporal = ET.SubElement(domain, "Grid", Name="squirmsim", GridType="Collection", CollectionType="Temporal")
        for i, time in enumerate(np.union1d(frame_times, field_times)):
            frame = int(np.searchsorted(frame_times, time, side="right")) - 1
            snap = int(np.searchsorted(field_times, time, side="right")) - 1
            spatial = ET.SubElement(temporal, "Grid", Name=f"t{i}", GridType="Collection", CollectionType="Spatial")
            ET.SubElement(spatial, "Time", Value=repr(float(time)))
            if snap >= 0:
                _field_grid(spatial, refs, fields, snap)
            if frame >= 0:
                for sp in t.species:
                    _particle_grid(spatial, refs, sp, frame)
    ET.indent(root)
    xdmf_path.write_text('<?xml version="1.0" ?>\n' + ET.tostring(root, encoding="unicode") + "\n")
    return xdmf_path


def _field_grid(parent, refs: _Refs, fields, snap: int) -> None:
    path = "/fields/velocity/value"
    shape = fields.shape[1:]
    g = ET.SubElement(parent, "Grid", Name="velocity", GridType="Uniform")
    ET.SubElement(g, "Information", Name="step", Value=str(int(fields.steps[snap])))
    # Dimensions, origin and spacing all slowest axis first (XDMF's Z, Y, X order)
    ET.SubElement(g, "Topology", TopologyType="3DCoRectMesh", Dimensions=_dims(shape))
    geo = ET.SubElement(g, "Geometry", GeometryType="ORIGIN_DXDYDZ")
    for values in (fields.origin, fields.spacing):
        item = ET.SubElement(geo, "DataItem", Format="XML", Dimensions="3", NumberType="Float", Precision="8")
        item.text = " ".join(repr(float(v)) for v in values)
    attr = ET.SubElement(g, "Attribute", Name="velocity", AttributeType="Vector", Center="Node")
    refs.vector(attr, path, snap, shape, component_axis=1)


def _particle_grid(parent, refs: _Refs, sp, frame: int) -> None:
    base = f"/particles/{sp.name}"
    n = sp.count
    g = ET.SubElement(parent, "Grid", Name=sp.name, GridType="Uniform")
    ET.SubElement(g, "Topology", TopologyType="Polyvertex", NumberOfElements=str(n), NodesPerElement="1")
    geo = ET.SubElement(g, "Geometry", GeometryType="X_Y_Z")
    for c in _PERMUTED:
        refs.slab(geo, f"{base}/position/value", (frame, 0, c), (1, n, 1))
    attr = ET.SubElement(g, "Attribute", Name="radius", AttributeType="Scalar", Center="Node")
    if f"{base}/radius" in refs.f:
        refs.hdf(attr, f"{base}/radius")
    else:  # files without the per-particle array: inline constant
        item = ET.SubElement(attr, "DataItem", Format="XML", Dimensions=str(n), NumberType="Float", Precision="8")
        item.text = " ".join([repr(float(sp.radius))] * n)
    if sp.swimming:
        attr = ET.SubElement(g, "Attribute", Name="orientation", AttributeType="Vector", Center="Node")
        refs.vector(attr, f"{base}/orientation/value", frame, (n,), component_axis=2)


def check_xdmf(xdmf_path) -> list[str]:
    """Problems found in an XDMF file written here (empty list: consistent).

    Parses the XML (raises ET.ParseError if malformed) and checks that every HDF reference
    names an existing dataset of the stated shape and type, that hyperslabs lie inside
    their datasets, that JOINs add up, and that times increase.
    """
    xdmf_path = Path(xdmf_path)
    root = ET.parse(xdmf_path).getroot()
    problems, files = [], {}

    def dims(item):
        return tuple(int(v) for v in item.get("Dimensions", "").split())

    def size(item):
        return int(np.prod(dims(item)))

    try:
        for item in root.iter("DataItem"):
            kind = item.get("ItemType", "Uniform")
            if item.get("Format") == "HDF":
                ref = (item.text or "").strip()
                name, sep, path = ref.partition(":/")
                file = (xdmf_path.parent / name).resolve()
                if not sep or not file.exists():
                    problems.append(f"{ref}: no such file")
                    continue
                f = files[file] if file in files else files.setdefault(file, open_h5(file))
                if "/" + path not in f or not isinstance(f["/" + path], h5py.Dataset):
                    problems.append(f"{ref}: no such dataset")
                    continue
                ds = f["/" + path]
                if ds.shape != dims(item):
                    problems.append(f"{ref}: Dimensions {dims(item)} but dataset {ds.shape}")
                if _number_type(ds.dtype) != {k: item.get(k) for k in ("NumberType", "Precision")}:
                    problems.append(f"{ref}: NumberType/Precision do not match {ds.dtype}")
            elif kind == "HyperSlab":
                sel, data = list(item)
                start, stride, count = np.array(sel.text.split(), dtype=int).reshape(3, -1)
                last = start + (count - 1) * stride
                if np.any(start < 0) or np.any(last >= np.array(dims(data))):
                    problems.append(f"hyperslab {start}/{count} outside {dims(data)}")
                if tuple(count) != dims(item):
                    problems.append(f"hyperslab Dimensions {dims(item)} != count {tuple(count)}")
            elif kind == "Function":
                if size(item) != sum(size(child) for child in item):
                    problems.append(f"{item.get('Function')}: {dims(item)} != sum of its inputs")
            elif item.get("Format") == "XML" and len((item.text or "").split()) != size(item):
                problems.append(f"inline DataItem: {dims(item)} does not match its values")
    finally:
        for f in files.values():
            f.close()
    for grid in root.iter("Grid"):
        if grid.get("CollectionType") == "Temporal":
            times = [float(g.find("Time").get("Value")) for g in grid.findall("Grid")]
            if any(b <= a for a, b in zip(times, times[1:])):
                problems.append("times of the temporal collection do not increase")
    return problems
