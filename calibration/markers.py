"""ArUco / ChArUco detection with OpenCV 4.x and 5.x output shapes normalised.

OpenCV 5.x returns marker ids as ``(N,)`` and ``[]`` when nothing is found, 4.x as ``(N, 1)``
and ``None``; ChArUco corners come as ``(N, 2)`` or ``(N, 1, 2)``. Every function here returns
plain shapes: ``{id: (4, 2) float64}`` for markers, ``(N,)`` ids with ``(N, 2)`` corners for
ChArUco. Corners are in OpenCV pixel coordinates (pixel centres at integers), refined to
sub-pixel precision (``CORNER_REFINE_SUBPIX``: 0.06–0.25 px; NONE/CONTOUR bias corners about
0.5 px inward).
"""

from __future__ import annotations

import cv2
import numpy as np

from fab.fiducials import dictionary


def to_gray_u8(image: np.ndarray) -> np.ndarray:
    """An 8-bit single-channel copy of ``image`` for the detectors.

    Float images are taken as values in [0, 1]; 16-bit images are scaled to 8 bits; RGB
    channels are averaged.
    """
    a = np.asarray(image)
    kind = a.dtype
    if a.ndim == 3:
        a = a.astype(np.float32).mean(axis=2)
    if kind == np.uint8:
        return np.ascontiguousarray(np.clip(np.rint(a), 0, 255).astype(np.uint8))
    if kind == np.uint16:
        scaled = a.astype(np.float32) / 257.0
    elif kind.kind == "f":
        scaled = a.astype(np.float32) * 255.0
    else:
        raise ValueError(f"image must be uint8, uint16 or float, got {kind}")
    return np.clip(np.rint(np.nan_to_num(scaled)), 0, 255).astype(np.uint8)


def normalize_ids(ids: object) -> np.ndarray:
    """Marker or ChArUco ids as an ``(N,)`` int array (``None``/``[]``/``(N, 1)`` accepted)."""
    if ids is None:
        return np.zeros(0, dtype=np.int64)
    return np.asarray(ids, dtype=np.int64).reshape(-1)


def normalize_points(points: object) -> np.ndarray:
    """Corner arrays ``(N, 2)``, ``(N, 1, 2)`` or ``None`` as ``(N, 2)`` float64."""
    if points is None:
        return np.zeros((0, 2), dtype=np.float64)
    a = np.asarray(points, dtype=np.float64)
    return a.reshape(-1, 2)


def detector_parameters() -> cv2.aruco.DetectorParameters:
    """Detector settings used everywhere: sub-pixel corner refinement."""
    params = cv2.aruco.DetectorParameters()
    params.cornerRefinementMethod = cv2.aruco.CORNER_REFINE_SUBPIX
    params.cornerRefinementWinSize = 5
    params.cornerRefinementMaxIterations = 50
    params.cornerRefinementMinAccuracy = 0.01
    return params


def marker_detector(dict_: cv2.aruco.Dictionary | None = None) -> cv2.aruco.ArucoDetector:
    """An ``ArucoDetector`` for ``dict_`` (default: the layer fiducial dictionary)."""
    return cv2.aruco.ArucoDetector(dict_ if dict_ is not None else dictionary(),
                                   detector_parameters(), cv2.aruco.RefineParameters())


def detect_markers(
    image: np.ndarray, dict_: cv2.aruco.Dictionary | None = None
) -> dict[int, np.ndarray]:
    """Detect ArUco markers.

    Parameters
    ----------
    image
        Grey or RGB, uint8/uint16 or float in [0, 1].
    dict_
        Dictionary (default: :func:`fab.fiducials.dictionary`, ``DICT_4X4_250``).

    Returns
    -------
    dict
        ``id -> (4, 2)`` float64 corners (TL, TR, BR, BL as printed). A marker id seen twice
        (a reflection, a second copy) is dropped: its position would be ambiguous.
    """
    corners, ids, _ = marker_detector(dict_).detectMarkers(to_gray_u8(image))
    ids_ = normalize_ids(ids)
    out: dict[int, np.ndarray] = {}
    seen: set[int] = set()
    for i, c in zip(ids_, corners):
        i = int(i)
        if i in seen:
            out.pop(i, None)
            continue
        seen.add(i)
        out[i] = np.asarray(c, dtype=np.float64).reshape(4, 2)
    return out


def detect_charuco(
    image: np.ndarray, board: cv2.aruco.CharucoBoard
) -> tuple[np.ndarray, np.ndarray]:
    """Detect a ChArUco board's chessboard corners.

    Returns
    -------
    ids, corners
        ``(N,)`` int64 corner ids and ``(N, 2)`` float64 pixel positions (``N`` may be 0).
    """
    det = cv2.aruco.CharucoDetector(board, cv2.aruco.CharucoParameters(), detector_parameters(),
                                    cv2.aruco.RefineParameters())
    ch_corners, ch_ids, _, _ = det.detectBoard(to_gray_u8(image))
    ids = normalize_ids(ch_ids)
    pts = normalize_points(ch_corners)
    if len(ids) != len(pts):
        raise RuntimeError(f"OpenCV returned {len(ids)} ChArUco ids for {len(pts)} corners")
    return ids, pts
