"""Emotional effects for EBCIL (paper Sec. VI): rendered cartoon faces and an Eigenfaces expression classifier.

The paper recognises the third agent's facial expression (angry, unhappy, happy; plus neutral) with
Eigenfaces [39] after cropping the face [40].  Here:

* :func:`render_face` draws cartoon faces with OpenCV — expression in the eyebrows and the mouth, identity
  jitter in face shape, feature placement, position, lighting and noise — alone (``size x size``) or inside a
  larger cluttered scene (``scene_size``);
* :func:`detect_face` finds and crops the face.  **Detector choice is explicit** (``face_detector``):
  ``"contour"`` (default) — a bright ellipse-shaped blob (thresholds from Otsu's level upwards, external
  contours, ellipse fit with solidity, aspect and contrast checks; the brightest candidate marks the face; of
  the large candidates around its centre, the best-fitting ellipse gives the box) — our fallback for the
  missing Haar cascades, suited to the rendered faces (a bright face on a darker scene), not to real photos;
  ``"haar"`` — OpenCV's Haar cascade, which needs
  ``cv2.CascadeClassifier`` and ``cv2.data.haarcascades`` files: opencv-python-headless 5.x ships neither, so
  this raises RuntimeError there; ``"none"`` — the image already is a face crop; or a callable
  ``gray -> (x, y, w, h)``;
* :class:`EigenfacesClassifier` — crops resized to ``crop_size``, standardised per image, PCA by SVD
  (eigenfaces), nearest class mean in eigenspace.
"""

from __future__ import annotations

from typing import Any, Callable, Sequence

import cv2
import numpy as np
import torch

__all__ = ["EXPRESSIONS", "render_face", "detect_face", "crop_face", "EigenfacesClassifier", "extract"]

EXPRESSIONS = ("angry", "unhappy", "happy", "neutral")

FaceDetector = str | Callable[[np.ndarray], tuple[int, int, int, int]]

_SHIFT = 4  # sub-pixel drawing precision (1/16 px)


def _p(x: float, y: float) -> tuple[int, int]:
    return int(round(x * (1 << _SHIFT))), int(round(y * (1 << _SHIFT)))


def _draw_face(img: np.ndarray, cx: float, cy: float, fw: float, fh: float, expression: str,
               rng: np.random.Generator, skin: float) -> None:
    """Draw one face (half-axes ``fw``, ``fh`` px) centred at (cx, cy) onto float image ``img`` in place."""
    ang = float(rng.uniform(-6, 6))
    canvas = np.zeros(img.shape, np.uint8)
    cv2.ellipse(canvas, _p(cx, cy), _p(fw, fh), ang, 0, 360, 255, -1, cv2.LINE_AA, _SHIFT)
    a = canvas.astype(np.float64) / 255.0
    img[:] = img * (1 - a) + skin * a
    dark = float(rng.uniform(10, 50))
    th = max(1, int(round(fh * rng.uniform(0.07, 0.10))))
    ex, ey = fw * rng.uniform(0.36, 0.46), fh * rng.uniform(-0.22, -0.12)  # eye offsets
    er = fh * rng.uniform(0.07, 0.10)
    feat = np.zeros(img.shape, np.uint8)
    for s in (-1, 1):
        cv2.ellipse(feat, _p(cx + s * ex, cy + ey), _p(er * 1.2, er), 0, 0, 360, 255, -1, cv2.LINE_AA, _SHIFT)
    # eyebrows: (inner height, outer height) above the eye, in units of fh
    by = {"angry": (0.05, 0.24), "unhappy": (0.26, 0.08), "happy": (0.22, 0.20), "neutral": (0.16, 0.16)}
    bi, bo = by[expression]
    jit = rng.uniform(-0.03, 0.03)
    for s in (-1, 1):
        inner = (cx + s * ex * 0.35, cy + ey - fh * (0.12 + bi + jit))
        outer = (cx + s * ex * 1.45, cy + ey - fh * (0.12 + bo + jit))
        cv2.line(feat, _p(*inner), _p(*outer), 255, th, cv2.LINE_AA, _SHIFT)
    my, mw = cy + fh * rng.uniform(0.38, 0.48), fw * rng.uniform(0.38, 0.52)
    if expression == "happy":  # smile: lower half-ellipse
        cv2.ellipse(feat, _p(cx, my - fh * 0.06), _p(mw, fh * 0.16), 0, 0, 180, 255, th, cv2.LINE_AA, _SHIFT)
    elif expression == "unhappy":  # frown: upper half-ellipse
        cv2.ellipse(feat, _p(cx, my + fh * 0.10), _p(mw, fh * 0.14), 0, 180, 360, 255, th, cv2.LINE_AA, _SHIFT)
    elif expression == "angry":  # open, shouting mouth
        cv2.ellipse(feat, _p(cx, my), _p(mw * 0.7, fh * 0.12), 0, 0, 360, 255, -1, cv2.LINE_AA, _SHIFT)
    else:  # neutral: straight line
        cv2.line(feat, _p(cx - mw * 0.8, my), _p(cx + mw * 0.8, my), 255, th, cv2.LINE_AA, _SHIFT)
    if ang:
        rot = cv2.getRotationMatrix2D((cx, cy), -ang, 1.0)
        feat = cv2.warpAffine(feat, rot, (img.shape[1], img.shape[0]), flags=cv2.INTER_LINEAR)
    a = feat.astype(np.float64) / 255.0
    img[:] = img * (1 - a) + dark * a


def render_face(expression: str, rng: np.random.Generator, size: int = 64, *,
                scene_size: tuple[int, int] | None = None, return_box: bool = False) -> Any:
    """A cartoon face with ``expression`` (one of :data:`EXPRESSIONS`) as uint8 grayscale.

    With ``scene_size=None`` the result is ``[size, size]`` with the face filling most of it (position, shape and
    lighting jittered); with ``scene_size=(H, W)`` it is an ``[H, W]`` scene with darker clutter and one face
    about ``size`` pixels tall at a random place.  ``rng`` (``np.random.Generator``) draws the identity jitter.
    ``return_box=True`` returns ``(image, (x, y, w, h))`` with the drawn face's bounding box (ground truth).
    """
    if expression not in EXPRESSIONS:
        raise ValueError(f"unknown expression {expression!r}; expected one of {EXPRESSIONS}")
    if not isinstance(rng, np.random.Generator):
        raise ValueError("rng must be a numpy.random.Generator (np.random.default_rng(seed))")
    if size < 24:
        raise ValueError(f"size must be at least 24 pixels, got {size}")
    skin = float(rng.uniform(175, 235))
    if scene_size is None:
        H = W = int(size)
        img = np.full((H, W), float(rng.uniform(25, 90)))
        fh = size * rng.uniform(0.40, 0.45)
        fw = fh * rng.uniform(0.72, 0.88)
        cx, cy = W / 2 + rng.uniform(-0.05, 0.05) * W, H / 2 + rng.uniform(-0.04, 0.04) * H
    else:
        H, W = int(scene_size[0]), int(scene_size[1])
        if H < size + 4 or W < size + 4:
            raise ValueError(f"scene_size {scene_size} must exceed the face size {size} in both dimensions")
        img = np.full((H, W), float(rng.uniform(25, 70)))
        for _ in range(int(rng.integers(4, 9))):  # clutter, darker than the face
            col = float(rng.uniform(40, 130))
            x0, y0 = int(rng.integers(0, W)), int(rng.integers(0, H))
            if rng.random() < 0.5:
                cv2.rectangle(img, (x0, y0), (x0 + int(rng.integers(8, W // 3)), y0 + int(rng.integers(8, H // 3))),
                              col, -1)
            else:
                cv2.circle(img, (x0, y0), int(rng.integers(5, min(H, W) // 6)), col, -1)
        fh = size * rng.uniform(0.45, 0.5)
        fw = fh * rng.uniform(0.72, 0.88)
        cx, cy = rng.uniform(fw + 2, W - fw - 2), rng.uniform(fh + 2, H - fh - 2)
    _draw_face(img, cx, cy, fw, fh, expression, rng, skin)
    yy, xx = np.mgrid[0:H, 0:W]
    g = rng.normal(0, 1, 2)
    img += 12.0 * (g[0] * (xx / W - 0.5) + g[1] * (yy / H - 0.5))  # lighting gradient
    img += rng.normal(0.0, rng.uniform(2, 7), img.shape)  # sensor noise
    out = np.clip(img, 0, 255).astype(np.uint8)
    if return_box:
        return out, (int(round(cx - fw)), int(round(cy - fh)), int(round(2 * fw)), int(round(2 * fh)))
    return out


# ----------------------------------------------------------------------------------------------- detection
def _as_gray(image: Any) -> np.ndarray:
    img = np.asarray(image)
    if img.size == 0:
        raise ValueError("face image: empty image")
    if img.ndim == 3 and img.shape[2] == 3:
        img = cv2.cvtColor(img.astype(np.uint8) if img.dtype != np.uint8 else img, cv2.COLOR_BGR2GRAY)
    if img.ndim != 2:
        raise ValueError(f"face image: expected [H, W] grayscale or [H, W, 3] BGR, got shape {img.shape}")
    if img.dtype != np.uint8:
        f = img.astype(np.float64)
        if not np.isfinite(f).all():
            raise ValueError("face image: contains NaN or Inf values")
        if f.min() < 0 or f.max() > 255:
            raise ValueError("face image: values outside [0, 255]")
        img = f.astype(np.uint8)
    if min(img.shape) < 8:
        raise ValueError(f"face image: {img.shape} is too small")
    return img


_RING = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (7, 7))


def _contour_face(gray: np.ndarray, min_area_frac: float = 0.02, min_contrast: float = 15.0
                  ) -> tuple[int, int, int, int]:
    """Face box: over thresholds from Otsu's level upwards, collect the ellipse-shaped blobs; the brightest
    marks the face; of the blobs around its centre (at least half the largest), the best ellipse fit gives
    the box.  A blob must be at least ``min_contrast`` grey levels brighter than a 3-pixel ring around it."""
    blur = cv2.GaussianBlur(gray, (5, 5), 0)
    otsu, _ = cv2.threshold(blur, 0, 255, cv2.THRESH_BINARY + cv2.THRESH_OTSU)
    top = float(np.percentile(blur, 99.5))
    cands: list[tuple] = []  # (contour, area, mean level, centre, |area / ellipse area - 1|)
    for level in np.linspace(otsu, max(otsu, top - 10.0), 6):
        mask = (blur > level).astype(np.uint8) * 255
        contours, _ = cv2.findContours(mask, cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_NONE)
        for c in contours:
            area = cv2.contourArea(c)
            if area < min_area_frac * gray.size or len(c) < 5:
                continue
            centre, (d1, d2), _ = cv2.fitEllipse(c)
            ell = np.pi * d1 * d2 / 4
            if ell <= 0 or not (0.8 <= area / ell <= 1.15) or not (0.55 <= min(d1, d2) / max(d1, d2) <= 1.0):
                continue
            inside = np.zeros(gray.shape, np.uint8)
            cv2.drawContours(inside, [c], -1, 255, -1)
            ring = cv2.dilate(inside, _RING) & ~inside
            if cv2.countNonZero(ring) < 0.5 * len(c):  # touches the border all round: no surroundings
                continue
            mean = float(cv2.mean(blur, mask=inside)[0])
            if mean - float(cv2.mean(blur, mask=ring)[0]) < min_contrast:
                continue
            cands.append((c, area, mean, centre, abs(area / ell - 1.0)))
    if not cands:
        raise ValueError("no face detected (contour detector: no bright ellipse-shaped blob)")
    centre = max(cands, key=lambda k: k[2])[3]
    holders = [k for k in cands if cv2.pointPolygonTest(k[0], (float(centre[0]), float(centre[1])), False) >= 0]
    big = max(k[1] for k in holders)
    face = min((k for k in holders if k[1] >= 0.5 * big), key=lambda k: k[4])[0]  # best ellipse fit
    (ex, ey), (d1, d2), ang = cv2.fitEllipse(face)
    x0, y0, w, h = cv2.boundingRect(np.round(cv2.ellipse2Poly((int(ex), int(ey)), (int(d1 / 2), int(d2 / 2)),
                                                                int(ang), 0, 360, 10)).astype(np.int32))
    x1, y1 = min(x0 + w, gray.shape[1]), min(y0 + h, gray.shape[0])
    x0, y0 = max(x0, 0), max(y0, 0)
    return x0, y0, x1 - x0, y1 - y0


def _haar_face(gray: np.ndarray) -> tuple[int, int, int, int]:
    cascade_cls = getattr(cv2, "CascadeClassifier", None)
    base = getattr(getattr(cv2, "data", None), "haarcascades", None)
    if cascade_cls is None or base is None:
        raise RuntimeError("face_detector='haar' needs cv2.CascadeClassifier and cv2.data.haarcascades, which "
                           f"this OpenCV build ({cv2.__version__}) lacks; use face_detector='contour'")
    cascade = cascade_cls(base + "haarcascade_frontalface_default.xml")
    if cascade.empty():
        raise RuntimeError(f"Haar cascade file missing under {base}; use face_detector='contour'")
    faces = cascade.detectMultiScale(gray, scaleFactor=1.1, minNeighbors=4)
    if len(faces) == 0:
        raise ValueError("no face detected (Haar cascade)")
    x, y, w, h = max(faces, key=lambda f: f[2] * f[3])
    return int(x), int(y), int(w), int(h)


def detect_face(image: Any, face_detector: FaceDetector = "contour") -> tuple[int, int, int, int]:
    """Bounding box ``(x, y, w, h)`` of the face in ``image`` with the chosen detector (see module docstring)."""
    gray = _as_gray(image)
    if callable(face_detector):
        return tuple(int(v) for v in face_detector(gray))  # type: ignore[return-value]
    if face_detector == "contour":
        return _contour_face(gray)
    if face_detector == "haar":
        return _haar_face(gray)
    if face_detector == "none":
        return 0, 0, gray.shape[1], gray.shape[0]
    raise ValueError(f"face_detector must be 'contour', 'haar', 'none' or a callable, got {face_detector!r}")


def crop_face(image: Any, face_detector: FaceDetector = "contour", crop_size: int = 32) -> np.ndarray:
    """Detected face cropped, resized to ``crop_size x crop_size``, standardised inside the inscribed oval (the
    corners, background, are set to 0) -> float64 vector of ``crop_size**2``."""
    gray = _as_gray(image)
    x, y, w, h = detect_face(gray, face_detector)
    if w < 4 or h < 4:
        raise ValueError(f"face box {(x, y, w, h)} is too small")
    crop = cv2.resize(gray[y:y + h, x:x + w], (crop_size, crop_size), interpolation=cv2.INTER_AREA)
    inside = _oval_mask(crop_size)
    v = crop.astype(np.float64).ravel()
    sd = v[inside].std()
    if sd < 1e-6:
        raise ValueError("face crop is uniform (no features)")
    return np.where(inside, (v - v[inside].mean()) / sd, 0.0)


def _oval_mask(n: int) -> np.ndarray:
    """Flattened boolean mask of the oval inscribed in an ``n x n`` crop (the background corners are dropped)."""
    c = (np.arange(n) + 0.5) / n - 0.5
    return ((c[:, None] / 0.5) ** 2 + (c[None, :] / 0.5) ** 2 <= 0.95).ravel()


# ----------------------------------------------------------------------------------------------- Eigenfaces
class EigenfacesClassifier:
    """Eigenfaces expression classifier [39]: PCA of face crops, nearest class mean in eigenspace (Sec. VI).

    ``n_components`` eigenfaces (capped by the training set's rank), crops of ``crop_size`` pixels found by
    ``face_detector`` (explicit choice; see :func:`detect_face`).
    """

    def __init__(self, n_components: int = 20, face_detector: FaceDetector = "contour", crop_size: int = 32):
        if n_components < 1:
            raise ValueError(f"n_components must be >= 1, got {n_components}")
        if crop_size < 8:
            raise ValueError(f"crop_size must be >= 8, got {crop_size}")
        self.n_components = int(n_components)
        self.face_detector = face_detector
        self.crop_size = int(crop_size)
        self.classes_: list[str] = []

    def _features(self, images: Sequence[Any]) -> np.ndarray:
        return np.stack([crop_face(im, self.face_detector, self.crop_size) for im in images])

    def fit(self, images: Sequence[Any], labels: Sequence[str]) -> "EigenfacesClassifier":
        """Learn the mean face, the eigenfaces and each class's mean projection."""
        if len(images) == 0:
            raise ValueError("fit: no training images")
        if len(images) != len(labels):
            raise ValueError(f"fit: {len(images)} images but {len(labels)} labels")
        classes = sorted(set(labels))
        if len(classes) < 2:
            raise ValueError("fit: need at least two expression classes")
        X = self._features(images)
        self.mean_ = X.mean(axis=0)
        _, s, vt = np.linalg.svd(X - self.mean_, full_matrices=False)
        k = min(self.n_components, int((s > 1e-8 * s[0]).sum()))
        self.components_ = vt[:k]  # eigenfaces [k, d]
        Z = (X - self.mean_) @ self.components_.T
        y = np.asarray(labels)
        self.classes_ = classes
        self.class_means_ = np.stack([Z[y == c].mean(axis=0) for c in classes])
        resid = Z - self.class_means_[np.searchsorted(classes, y)]
        self.sigma2_ = max(float((resid ** 2).mean()), 1e-12)  # pooled within-class variance per component
        return self

    def _check_fitted(self) -> None:
        if not self.classes_:
            raise ValueError("EigenfacesClassifier is not fitted; call fit() first")

    def project(self, images: Sequence[Any]) -> np.ndarray:
        """Eigenspace coordinates ``[N, k]`` of face images."""
        self._check_fitted()
        return (self._features(images) - self.mean_) @ self.components_.T

    def distances(self, images: Sequence[Any]) -> np.ndarray:
        """Euclidean distances ``[N, C]`` in eigenspace to each class mean (columns follow ``classes_``)."""
        Z = self.project(images)
        return np.linalg.norm(Z[:, None, :] - self.class_means_[None], axis=2)

    def predict_proba(self, images: Sequence[Any]) -> np.ndarray:
        """Class posteriors ``[N, C]`` under isotropic Gaussians of pooled variance around the class means."""
        d2 = -0.5 * self.distances(images) ** 2 / self.sigma2_
        d2 -= d2.max(axis=1, keepdims=True)
        p = np.exp(d2)
        return p / p.sum(axis=1, keepdims=True)

    def predict_many(self, images: Sequence[Any]) -> list[str]:
        """Labels of several images."""
        return [self.classes_[i] for i in self.distances(images).argmin(axis=1)]

    def predict(self, image: Any) -> str:
        """Label of one face image (nearest class mean in eigenspace)."""
        return self.predict_many([image])[0]


def extract(raw: Any, *, face_detector: FaceDetector = "contour", crop_size: int = 32) -> "Any":
    """Emotion perception ``[1, crop_size**2]``: the detected, cropped, standardised face (Eigenfaces input)."""
    return torch.from_numpy(crop_face(raw, face_detector, crop_size)[None, :].copy())
