"""DICOM series (a folder of single-frame slices, pydicom) as label maps in RAS millimetres.

Each slice gives ImagePositionPatient S (mm, LPS, centre of its first voxel),
ImageOrientationPatient (row direction X: the way the column index grows; column direction Y:
the way the row index grows) and PixelSpacing (between rows, between columns). Slices are
ordered along the normal X x Y; with slice step D between consecutive slices, voxel (i, j, k)
(column i, row j, slice k) sits at

    LPS = S_0 + i * col_spacing * X + j * row_spacing * Y + k * D,

and RAS = diag(-1, -1, 1) LPS, the project's image world frame. Stored values are the labels
(RescaleSlope/Intercept applied when present). Slices must share orientation, spacing and size
and be evenly spaced (1 % tolerance): anything else is rejected naming the file and tag.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from ..errors import InputError

LPS_TO_RAS = np.diag([-1.0, -1.0, 1.0, 1.0])


def is_dicom_folder(folder: str | Path) -> bool:
    """Whether ``folder`` holds DICOM files (the "DICM" mark at byte 128 of a Part-10 file),
    told by content, not by name."""
    for f in Path(folder).iterdir():
        if f.is_file():
            with open(f, "rb") as fh:
                fh.seek(128)
                if fh.read(4) == b"DICM":
                    return True
    return False


def read_dicom_series(folder: str | Path) -> tuple[np.ndarray, np.ndarray]:
    """(labels (I, J, K), 4x4 RAS affine of voxel-centre indices) of the series in ``folder``."""
    import pydicom
    from pydicom.errors import InvalidDicomError

    folder = Path(folder)
    slices = []
    for f in sorted(p for p in folder.iterdir() if p.is_file()):
        try:
            ds = pydicom.dcmread(f)
        except (InvalidDicomError, OSError):
            continue  # not a DICOM file (README, DICOMDIR index, ...)
        if "PixelData" in ds:
            slices.append((f, ds))
    if not slices:
        raise InputError(str(folder), "", "no DICOM image slices in this folder")
    f0, ds0 = slices[0]
    for tag in ("ImagePositionPatient", "ImageOrientationPatient", "PixelSpacing"):
        for f, ds in slices:
            if tag not in ds:
                raise InputError(str(f), tag, "missing: the slice has no patient frame")
    iop = np.asarray(ds0.ImageOrientationPatient, float)
    X, Y = iop[:3], iop[3:]
    if abs(np.linalg.norm(X) - 1) > 1e-3 or abs(np.linalg.norm(Y) - 1) > 1e-3 or abs(X @ Y) > 1e-3:
        raise InputError(str(f0), "ImageOrientationPatient", "row and column directions must be orthonormal")
    normal = np.cross(X, Y)
    row_sp, col_sp = (float(v) for v in ds0.PixelSpacing)
    shape = (int(ds0.Rows), int(ds0.Columns))
    for f, ds in slices:
        if not np.allclose(np.asarray(ds.ImageOrientationPatient, float), iop, atol=1e-4):
            raise InputError(str(f), "ImageOrientationPatient", "differs between slices")
        if not np.allclose(np.asarray(ds.PixelSpacing, float), (row_sp, col_sp), rtol=1e-4):
            raise InputError(str(f), "PixelSpacing", "differs between slices")
        if (int(ds.Rows), int(ds.Columns)) != shape:
            raise InputError(str(f), "Rows", "slice size differs between slices")
    pos = np.array([np.asarray(ds.ImagePositionPatient, float) for _, ds in slices])
    order = np.argsort(pos @ normal, kind="stable")
    pos = pos[order]
    if len(pos) > 1:
        steps = np.diff(pos, axis=0)
        step = steps.mean(axis=0)
        size = float(np.linalg.norm(step))
        if size < 1e-6 or np.any(np.linalg.norm(steps - step, axis=1) > 0.01 * size):
            raise InputError(str(folder), "ImagePositionPatient", "slices are not evenly spaced")
    else:
        thick = float(getattr(ds0, "SliceThickness", 1.0) or 1.0)
        step = normal * thick
    vol = np.empty((shape[1], shape[0], len(pos)), np.float64)
    for k, idx in enumerate(order):
        f, ds = slices[idx]
        img = np.asarray(ds.pixel_array, np.float64)
        slope = float(getattr(ds, "RescaleSlope", 1) or 1)
        vol[:, :, k] = (img * slope + float(getattr(ds, "RescaleIntercept", 0) or 0)).T
    lps = np.eye(4)
    lps[:3, 0] = X * col_sp
    lps[:3, 1] = Y * row_sp
    lps[:3, 2] = step
    lps[:3, 3] = pos[0]
    return vol, LPS_TO_RAS @ lps


def write_dicom_series(folder: str | Path, data: np.ndarray, affine: np.ndarray) -> list[Path]:
    """Write labels (I, J, K) with a RAS affine (orthogonal first two columns) as one slice per
    k: ``slice_0000.dcm``, ... (Secondary Capture, 16-bit unsigned)."""
    import pydicom
    from pydicom.dataset import FileMetaDataset
    from pydicom.uid import ExplicitVRLittleEndian, SecondaryCaptureImageStorage, generate_uid

    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    lps = LPS_TO_RAS @ np.asarray(affine, float)
    col_sp, row_sp = np.linalg.norm(lps[:3, 0]), np.linalg.norm(lps[:3, 1])
    X, Y = lps[:3, 0] / col_sp, lps[:3, 1] / row_sp
    series, study = generate_uid(), generate_uid()
    out = []
    for k in range(data.shape[2]):
        meta = FileMetaDataset()
        meta.MediaStorageSOPClassUID = SecondaryCaptureImageStorage
        meta.MediaStorageSOPInstanceUID = generate_uid()
        meta.TransferSyntaxUID = ExplicitVRLittleEndian
        ds = pydicom.Dataset()
        ds.file_meta = meta
        ds.SOPClassUID = SecondaryCaptureImageStorage
        ds.SOPInstanceUID = meta.MediaStorageSOPInstanceUID
        ds.StudyInstanceUID, ds.SeriesInstanceUID = study, series
        ds.Modality = "SEG"
        ds.InstanceNumber = k + 1
        ds.ImagePositionPatient = [float(v) for v in lps[:3, 3] + k * lps[:3, 2]]
        ds.ImageOrientationPatient = [float(v) for v in (*X, *Y)]
        ds.PixelSpacing = [float(row_sp), float(col_sp)]
        ds.SliceThickness = float(np.linalg.norm(lps[:3, 2]))
        ds.Rows, ds.Columns = int(data.shape[1]), int(data.shape[0])
        ds.SamplesPerPixel, ds.PhotometricInterpretation = 1, "MONOCHROME2"
        ds.BitsAllocated, ds.BitsStored, ds.HighBit, ds.PixelRepresentation = 16, 16, 15, 0
        ds.PixelData = np.ascontiguousarray(data[:, :, k].T, np.uint16).tobytes()
        path = folder / f"slice_{k:04d}.dcm"
        ds.save_as(path, enforce_file_format=True)
        out.append(path)
    return out
