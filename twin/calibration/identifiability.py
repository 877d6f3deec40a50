"""What the logs determine: the fit's Jacobian, its singular values, uncertainties, correlations.

With J the Jacobian of the weighted residuals r (frame-noise units) in the fit's coordinates x
(:mod:`twin.calibration.parameters`), and s^2 = |r|^2 / (n - p) (1 when the twin explains the
frames down to their noise; larger is model error, by which the uncertainties grow):

* **covariance** C = s^2 (J^T J)^-1 (Gauss-Newton; s^2 over n - p - 2 B, the B segments'
  start unknowns counted); its diagonal gives each parameter's standard deviation, its
  normalised off-diagonal the correlations;
* **scatter between segments**: the estimate without segment b, one Gauss-Newton step from the
  optimum on the other segments, and the jackknife variance (B - 1)/B sum (d_b - mean)^2 over
  the B segments -- the part of the error that differs from move to move (model error that the
  noise alone would not show);
* **the twin's discretisation**: the step the estimate takes when the twin's mesh is refined
  (every link's elements doubled), |dx| = |(J^T J)^-1 J^T (r_refined - r)| at the optimum;
* the reported uncertainty is the larger of the two standard deviations, with the
  discretisation's step added in quadrature;
* whether a parameter *can* be determined is a question of the logs' information, not of the
  misfit at the point where it is asked: it is decided on (J^T J)^-1 alone (frame noise, s = 1);
* **identifiability**: the singular values of J with unit columns; the collinearity index
  1 / sigma_min (Brun et al., Water Res. 35, 2001) says how much worse the weakest combination
  is determined than any parameter alone.  A parameter is *not determined by the logs* when its
  standard deviation at the frames' noise exceeds :data:`STD_LIMIT` of its size (in x: half
  its value; for a friction, half its scale or half the value reached, the larger), or when
  it dominates a combination whose singular value is below 1 / :data:`COLLINEARITY_LIMIT` of
  the largest (a forward difference of the 0.2 % step resolves angles between columns down to
  ~1e-3, so such a combination is not resolved at all).  Those
  are fixed at the spec's value, one at a time, the worst first, and the rest is assessed again.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

STD_LIMIT = 0.5
COLLINEARITY_LIMIT = 1e3
CORRELATION_NOTE = 0.95


@dataclass(frozen=True, eq=False)
class Assessment:
    """What a Jacobian says about the parameters (order of ``names``).

    Attributes
    ----------
    names : tuple of str
    determined : ndarray of bool
        The parameters the logs determine (the others were fixed, see ``reasons``).
    reasons : dict
        Name -> why it is not determined.
    sensitivity : ndarray
        Column norms of J: the weighted residual's change per unit x (0 where insensitive).
    singular_values : ndarray
        Of J with unit columns, over the determined parameters, descending.
    collinearity_index : float
        1 / smallest of those.
    weakest_direction : dict
        Name -> component of the least determined combination (unit columns) of all requested
        parameters.
    birge_ratio : float
        s = sqrt(|r|^2 / (n - p)).
    std_x, std_jackknife_x : ndarray
        Standard deviations in x from C and from the scatter between segments (NaN where not
        determined, or with fewer than three segments).
    correlation : ndarray
        Correlations of the determined parameters (NaN rows and columns elsewhere).
    mesh_shift_x : ndarray or None
        How far the estimate moves (|dx|) when the twin's mesh is refined, if computed.
    """

    names: tuple[str, ...]
    determined: np.ndarray
    reasons: dict
    sensitivity: np.ndarray
    singular_values: np.ndarray
    collinearity_index: float
    weakest_direction: dict
    birge_ratio: float
    std_x: np.ndarray
    std_jackknife_x: np.ndarray
    correlation: np.ndarray
    mesh_shift_x: np.ndarray | None = None

    @property
    def uncertainty_x(self) -> np.ndarray:
        """The reported standard deviation in x: the larger of the two statistical ones, with
        the twin's discretisation (:func:`mesh_shift`) added in quadrature when known."""
        statistical = np.fmax(self.std_x, self.std_jackknife_x)
        if self.mesh_shift_x is None:
            return statistical
        return np.hypot(statistical, np.where(np.isfinite(self.mesh_shift_x),
                                              self.mesh_shift_x, 0.0))

    def as_dict(self) -> dict:
        return {"determined": [n for n, d in zip(self.names, self.determined) if d],
                "not_determined": dict(self.reasons),
                "singular_values": self.singular_values.tolist(),
                "collinearity_index": self.collinearity_index,
                "weakest_direction": self.weakest_direction,
                "birge_ratio": self.birge_ratio,
                "correlation": {a: {b: _finite(self.correlation[i, j])
                                    for j, b in enumerate(self.names)}
                                for i, a in enumerate(self.names)}}


def _finite(v: float) -> float | None:
    return float(v) if math.isfinite(v) else None


def _unit_svd(J: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    norms = np.linalg.norm(J, axis=0)
    _, sv, vt = np.linalg.svd(J / np.where(norms > 0, norms, 1.0), full_matrices=False)
    return norms, sv, vt


def assess(J: np.ndarray, r: np.ndarray, segments: np.ndarray, names: tuple[str, ...],
           candidates: np.ndarray | None = None, n_nuisance: int = 0,
           magnitudes: np.ndarray | None = None) -> Assessment:
    """Assess the parameters ``names`` (columns of ``J``) at residuals ``r``.

    Parameters
    ----------
    J : ndarray, shape (n, p)
    r : ndarray, shape (n,)
    segments : ndarray, shape (n,)
        The segment of each row (for the scatter between segments).
    names : tuple of str
    candidates : ndarray of bool, optional
        The parameters that may be determined (default all); the others count as fixed.
    n_nuisance : int
        Parameters already eliminated from ``r`` and ``J`` (the segments' starts): degrees of
        freedom s^2 does not have.
    magnitudes : ndarray, optional
        Each parameter's size in x units, at least 1 (default 1): the standard deviation that
        makes it "barely visible" is :data:`STD_LIMIT` times this (half its value; for a
        friction that starts at zero, half its scale or half the value reached, the larger).
    """
    n, p = J.shape
    size = np.ones(p) if magnitudes is None else np.maximum(1.0, np.abs(magnitudes))
    determined = np.ones(p, bool) if candidates is None else candidates.copy()
    reasons: dict[str, str] = {}
    norms, _, vt_all = _unit_svd(J)
    weakest = {name: float(c) for name, c in zip(names, vt_all[-1])}
    for i in np.flatnonzero(norms == 0.0):
        if determined[i]:
            determined[i] = False
            reasons[names[i]] = "the logs do not depend on it at all (zero sensitivity)"
    s2 = float(r @ r) / max(1, n - n_nuisance - int(determined.sum()))
    while determined.any():
        idx = np.flatnonzero(determined)
        _, sv, vt = _unit_svd(J[:, idx])
        if sv[-1] * COLLINEARITY_LIMIT < sv[0]:
            worst = int(np.argmax(np.abs(vt[-1])))
            reasons[names[idx[worst]]] = (
                "determined only in a combination with others: "
                + _combination(vt[-1], [names[i] for i in idx])
                + f" (singular value {sv[-1] / sv[0]:.1e} of the largest)")
            determined[idx[worst]] = False
            continue
        cov = np.linalg.inv(J[:, idx].T @ J[:, idx])
        std = np.sqrt(np.diag(cov))
        worst = int(np.argmax(std / size[idx]))
        if std[worst] > STD_LIMIT * size[idx[worst]]:
            partners = _partners(cov, worst, [names[i] for i in idx])
            reasons[names[idx[worst]]] = (
                f"the logs barely depend on it: +-{std[worst]:.3g} (1 s.d. at the frames' "
                f"noise, in units of its scale) if fitted{partners}")
            determined[idx[worst]] = False
            continue
        break
    idx = np.flatnonzero(determined)
    std_x = np.full(p, np.nan)
    jack = np.full(p, np.nan)
    corr = np.full((p, p), np.nan)
    sv = np.array([])
    if idx.size:
        _, sv, _ = _unit_svd(J[:, idx])
        cov = s2 * np.linalg.inv(J[:, idx].T @ J[:, idx])
        std_x[idx] = np.sqrt(np.diag(cov))
        corr[np.ix_(idx, idx)] = cov / np.outer(std_x[idx], std_x[idx])
        jack[idx] = jackknife_std(J[:, idx], r, segments)
    return Assessment(names, determined, reasons, norms, sv,
                      float(sv[0] / sv[-1]) if sv.size else math.nan, weakest,
                      math.sqrt(s2), std_x, jack, corr)


def _combination(direction: np.ndarray, names: list[str]) -> str:
    """``+0.71 d(crank_ej) - 0.70 d(mass_b)``: the components above 0.1."""
    terms = [f"{c:+.2f} d({name})" for c, name in zip(direction, names) if abs(c) > 0.1]
    return " ".join(terms)


def _partners(cov: np.ndarray, i: int, names: list[str]) -> str:
    std = np.sqrt(np.diag(cov))
    corr = cov[i] / (std[i] * std)
    others = [f"{names[j]} ({corr[j]:+.3f})" for j in np.argsort(-np.abs(corr))
              if j != i and abs(corr[j]) > CORRELATION_NOTE]
    return f"; correlated with {', '.join(others)}" if others else ""


def jackknife_std(J: np.ndarray, r: np.ndarray, segments: np.ndarray) -> np.ndarray:
    """Standard deviation in x from leaving out one segment at a time (NaN below three)."""
    labels = np.unique(segments)
    if labels.size < 3:
        return np.full(J.shape[1], np.nan)
    steps = []
    for b in labels:
        keep = segments != b
        step, *_ = np.linalg.lstsq(J[keep], -r[keep], rcond=None)
        steps.append(step)
    steps = np.array(steps)
    B = labels.size
    return np.sqrt((B - 1) / B * np.sum((steps - steps.mean(axis=0)) ** 2, axis=0))


def mesh_shift(J: np.ndarray, r: np.ndarray, r_refined: np.ndarray,
               determined: np.ndarray) -> np.ndarray:
    """|dx| of one Gauss-Newton step from the optimum when the twin's mesh is refined.

    At the optimum J^T r = 0; the refined twin's residuals r' there give the step
    dx = -(J^T J)^-1 J^T (r' - r): how much of the estimate is the twin's own discretisation
    (model error the noise does not show).  NaN where not determined.
    """
    out = np.full(J.shape[1], np.nan)
    idx = np.flatnonzero(determined)
    if idx.size:
        step, *_ = np.linalg.lstsq(J[:, idx], -(r_refined - r), rcond=None)
        out[idx] = np.abs(step)
    return out
