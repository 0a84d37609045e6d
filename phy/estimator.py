"""The channel-parameter estimator: delay-first cascade ESPRIT on the observed channel tensor
(docs/phy.md §Estimator).

Input H̃ (N, N_R, N_T) (docs/phy.md §Signal) and the radio configuration; output the K detected
paths with their TOA, AOA, AOD and complex gain.  The steps, with H_m = H̃ reshaped to
(N, N_R N_T), σ² the noise variance per entry, P = c/Δf and c/B = P/N:

1. **Column compression.**  The eigendecomposition of the Gram matrix H_m H_mᴴ = U Λ Uᴴ gives
   the singular values s_k = sqrt(λ_k) of H_m; keep the r_c ≥ 1 components with
   s_k > η σ (√N + √(N_R N_T)) (the Marchenko–Pastur edge of the noise, times η; at least the
   first) and Y = U_{r_c} diag(s_{r_c}) = H_m V_{r_c} (N × r_c), which holds all detectable
   signal energy.
2. **Delay smoothing.**  The Hankel covariance over a window L_τ (K = N - L_τ + 1 shifts),
   R[i, i'] = Σ_k Σ_c Y[i+k, c] conj(Y[i'+k, c]), forward–backward averaged,
   R ← (R + J conj(R) J)/2, and eigendecomposed through its real form Qᴴ R Q.  Paths with the
   same spatial signature are decorrelated by the shifts.
3. **Model order.**  d = #{λ_i(R) > κ λ_noise}, λ_noise the median of the lower half of the
   eigenvalues of R, capped at L_τ/2.  The threshold κ is calibrated on noise-only data
   (:func:`calibrate_threshold`) to a false-alarm rate α: with ``kept_columns`` (the default),
   α = P(d ≥ 1 | Y = W_r) for the step's own r_c kept columns, W_r an N × r_c white matrix
   (:func:`kept_column_statistics`), the noise those columns carry whatever kept them;
   without, α = P(d ≥ 1 | H̃ = W), the probability that a noise-only observation yields at
   least one path, whose compression keeps one column (a threshold 10 dB too high for a step
   that keeps 19, docs/calibration.md §Where a wall's paths go).
4. **TLS-ESPRIT in delay** on the d principal eigenvectors U_s (L_τ × d): the shift invariance
   U_s[1:] ≈ U_s[:-1] Ψ, solved in total least squares, eig(Ψ) = z_l = exp(-j 2π τ_l / P), so
   τ_l = -P ∠z_l / 2π modulo P.  Delays within ``resolution`` c/B of each other are merged
   (:func:`merge_delays`).
5. **Spatial signatures.**  G = A_τ⁺ H_m (d × N_R N_T) with A_τ[n, l] = exp(-j 2π n' τ_l / P);
   row l, reshaped to S_l (N_R × N_T), is Σ g a_R a_Tᴴ over the paths at delay τ_l, with noise
   σ_l² = σ² [(A_τᴴ A_τ)⁻¹]_ll per entry.  A rank test keeps the first singular pair and every
   further one above ρ σ_l (√N_R + √N_T): one path per kept pair (same-delay paths split).
6. **Angles** by least-squares shift invariance on each URA axis: for the q kept left singular
   vectors U_q, J₂ U_q = J₁ U_q Ψ_k per axis k, Ψ_k = E Φ_k E⁻¹ jointly diagonalised by
   eig(Ψ_1 + β Ψ_2); ν_k = ∠Φ_k / (2π s).  The UE steering vectors are U_q E, the BS's the
   conjugated rows of E⁻¹ diag(s_q) V_qᴴ, each a single-path shift-invariance problem.  (For q = 1
   this is ν_k = ∠(Σ J₁u^* ⊙ J₂u) / 2π s.)  Gains by least squares on the signature.
7. **Refinement** (``refine`` sweeps, SAGE-like): Newton steps on each path's single-path
   likelihood with the other paths cancelled — the angles on its delay's signature
   (:func:`refine_paths`), then the delay on its spatial projection H_m conj(a_R ⊗ conj a_T)
   (:func:`refine_delays`) — and the joint least-squares gains of all paths; estimates that
   describe one path twice are dropped (:func:`duplicates`) and the delays refined again.
8. **Unwrapping** modulo P against a reference τ_ref (the caller's, e.g. the predicted clock
   bias, or else the strongest path's own wrapped delay): τ ← τ_ref - m + mod(τ - τ_ref + m, P),
   and g ← g (-1)^{(N-1)k} for a shift by k periods (the centred delay phase).
9. **Delay floor** (``delay_crb``, default 0.1; ``None``: off): only the paths whose
   single-path delay bound (P/2π) √(6/(SNR_int (N² − 1))), SNR_int = |g|² N N_R N_T / σ², is at
   most ``delay_crb`` c/B are reported (0.1: SNR_int ≥ 11.8 dB; weaker paths are the early
   spurious paths of docs/calibration.md §Where a wall's paths go).

Shift invariance is unambiguous for element spacings up to half a wavelength.
"""

from __future__ import annotations

import itertools
import math
from dataclasses import dataclass

import numpy as np
import scipy.linalg
import scipy.linalg.blas
from numpy.typing import NDArray

from slam5g.phy.array import angles, element_coordinates, steering_from_frequencies
from slam5g.phy.config import SPEED_OF_LIGHT, ArrayConfig, PhyConfig
from slam5g.phy.crb import delay_snr
from slam5g.phy.signal import delay_response
from slam5g.phy.thresholds import Key, tabulated_threshold

Array = NDArray[np.float64]
CArray = NDArray[np.complex128]

#: The combination Ψ_1 + β Ψ_2 that pairs the two axes of a URA (any β off the real line works
#: generically; a fixed value keeps the estimator deterministic).
PAIRING = 0.618 * np.exp(0.9j)


@dataclass(frozen=True)
class EspritParams:
    """Parameters of the cascade ESPRIT estimator (docs/phy.md §Estimator).

    Attributes
    ----------
    false_alarm : α, the design probability that a noise-only observation yields ≥ 1 path.
    threshold : κ; ``None`` calibrates it for the configuration (:func:`detection_threshold`).
    compression : η, the column-compression threshold in units of the noise edge σ(√N + √(N_R N_T)).
    window : L_τ, the Hankel window in subcarriers; ``None`` is N // 2.
    max_order : cap on the number of delays d; ``None`` is L_τ // 2 (so that the lower half of
        the eigenvalues is noise).
    split : ρ, the rank test's threshold in units of a signature's noise edge σ_l(√N_R + √N_T).
    max_per_delay : cap on the paths split off one delay.
    refine : sweeps of the Newton refinement (step 7) of the angles on each delay's signature
        and of the delays on each path's spatial projection (0: the ESPRIT estimates as they are).
    margin : m [m], how far before the reference delay a path may lie when unwrapping.
    resolution : the delay resolution in units of c/B: ESPRIT delays closer than this are merged
        into one (two paths closer in delay are reported as one, or as a same-delay pair when
        their angles differ).
    calibration_trials : noise-only draws of the Monte Carlo calibration of κ.
    calibration_seed : its seed (the calibration is reproducible and cached per configuration).
    kept_columns : calibrate κ for the number r_c of columns the step keeps, κ(r_c), on white
        noise in r_c columns (:func:`kept_column_statistics`; the default); ``False``: on the
        noise-only observation, whose compression keeps one column in almost every draw.
    delay_crb : report only the paths whose single-path delay bound
        (:func:`~slam5g.phy.crb.delay_std` at the path's integrated SNR |g|² N N_R N_T / σ²) is
        at most ``delay_crb`` c/B: an SNR floor stated as a delay accuracy (docs/calibration.md
        §Where a wall's paths go); ``None``: all.
    """

    false_alarm: float = 0.01
    threshold: float | None = None
    compression: float = 1.0
    window: int | None = None
    max_order: int | None = None
    split: float = 1.5
    max_per_delay: int = 4
    refine: int = 3
    margin: float = 10.0
    resolution: float = 0.5
    calibration_trials: int = 4000
    calibration_seed: int = 20201207
    kept_columns: bool = True
    delay_crb: float | None = 0.1

    def __post_init__(self) -> None:
        if self.delay_crb is not None and not (math.isfinite(self.delay_crb) and self.delay_crb > 0):
            raise ValueError(f"EspritParams: delay_crb {self.delay_crb}, expected a number > 0 (of c/B)")
        if not 0.0 < self.false_alarm < 1.0:
            raise ValueError(f"EspritParams: false_alarm {self.false_alarm}, expected in (0, 1)")
        if self.threshold is not None and not (math.isfinite(self.threshold) and self.threshold > 0):
            raise ValueError(f"EspritParams: threshold {self.threshold}, expected a number > 0")
        for name in ("compression", "split", "resolution"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0):
                raise ValueError(f"EspritParams: {name} {value}, expected a number > 0")
        if not (math.isfinite(self.margin) and self.margin >= 0):
            raise ValueError(f"EspritParams: margin {self.margin}, expected a number of metres >= 0")
        if self.window is not None and self.window < 2:
            raise ValueError(f"EspritParams: window {self.window}, expected at least 2 subcarriers")
        if self.max_order is not None and self.max_order < 1:
            raise ValueError(f"EspritParams: max_order {self.max_order}, expected at least 1")
        if self.refine < 0:
            raise ValueError(f"EspritParams: refine {self.refine}, expected a number of sweeps >= 0")
        if self.max_per_delay < 1 or self.calibration_trials < 10:
            raise ValueError(
                f"EspritParams: max_per_delay {self.max_per_delay}, calibration_trials "
                f"{self.calibration_trials}, expected at least 1 and 10"
            )

    def window_for(self, subcarriers: int) -> int:
        """L_τ for N subcarriers (at most N - 1, so that there are two shifts)."""
        window = subcarriers // 2 if self.window is None else self.window
        if not 2 <= window <= subcarriers - 1:
            raise ValueError(f"EspritParams: window {window}, expected in 2..{subcarriers - 1}")
        return window

    def order_cap(self, window: int) -> int:
        """The largest d for a window L_τ."""
        cap = max(1, window // 2)
        return cap if self.max_order is None else min(cap, self.max_order)


@dataclass(frozen=True, eq=False)
class EstimatedPaths:
    """K estimated paths, sorted by TOA.

    Attributes
    ----------
    toa : (K,) TOA [m], unwrapped (docs/phy.md §Estimator).
    aoa_az, aoa_el : (K,) AOA in the vehicle frame [rad].
    aod_az, aod_el : (K,) AOD in the world frame [rad].
    gain : (K,) complex gain g (the model's, with the unwrapped TOA).
    nu_rx, nu_tx : (K, 2) spatial frequencies at the UE and at the BS [1].
    """

    toa: Array
    aoa_az: Array
    aoa_el: Array
    aod_az: Array
    aod_el: Array
    gain: CArray
    nu_rx: Array
    nu_tx: Array

    def __len__(self) -> int:
        return len(self.toa)

    @property
    def z(self) -> Array:
        """(K, 5) [τ, θ_az, θ_el, φ_az, φ_el] (docs/conventions.md §Measurement)."""
        return np.column_stack([self.toa, self.aoa_az, self.aoa_el, self.aod_az, self.aod_el]).reshape(-1, 5)

    @classmethod
    def empty(cls) -> EstimatedPaths:
        e = np.empty(0)
        return cls(e, e, e, e, e, np.empty(0, complex), np.empty((0, 2)), np.empty((0, 2)))


# --- Steps 1-3: compression, delay smoothing, model order ---------------------------------------


def gram_matrix(h_m: CArray) -> CArray:
    """H_m H_mᴴ (N × N) by a Hermitian rank-k update (half the work of a general product)."""
    h_m = np.asarray(h_m, dtype=complex)
    upper = scipy.linalg.blas.zherk(1.0, h_m.T, trans=2)  # (H_mᵀ)ᴴ H_mᵀ = conj(H_m H_mᴴ), upper part
    upper = np.triu(upper)
    return (upper + np.triu(upper, 1).conj().T).conj()


def compressed_columns(
    eigenvalues: Array, eigenvectors: CArray, noise_variance: float, columns: int, compression: float
) -> CArray:
    """Y = U_{r_c} diag(s_{r_c}) from the Gram eigendecomposition (step 1).

    Parameters
    ----------
    eigenvalues : (N,) eigenvalues of H_m H_mᴴ, ascending (scipy's order).
    eigenvectors : (N, N) their eigenvectors.
    noise_variance : σ².
    columns : N_R N_T.
    compression : η.

    Returns
    -------
    Y : (N, r_c), r_c ≥ 1.
    """
    s = np.sqrt(np.maximum(eigenvalues[::-1], 0.0))
    edge = compression * math.sqrt(noise_variance) * (math.sqrt(len(s)) + math.sqrt(columns))
    kept = max(1, int(np.count_nonzero(s > edge)))
    return eigenvectors[:, ::-1][:, :kept] * s[:kept]


def hankel_covariance(y: CArray, window: int) -> CArray:
    """The forward–backward averaged Hankel covariance of the columns of Y (step 2).

    R[i, i'] = Σ_{k=0}^{K-1} Σ_c Y[i+k, c] conj(Y[i'+k, c]) = Σ_k (Y Yᴴ)[k+i, k+i'], K = N - L_τ + 1,
    then (R + J conj(R) J)/2 with J the exchange matrix.  Formed as X Xᴴ from the Hankel matrix X
    (L_τ × K r_c) for few columns, else by summing the K diagonal blocks of Y Yᴴ.

    Returns
    -------
    R : (L_τ, L_τ) Hermitian and centro-Hermitian.
    """
    shifts = y.shape[0] - window + 1
    if y.shape[1] <= 8:
        x = np.lib.stride_tricks.sliding_window_view(y, window, axis=0).reshape(-1, window)
        r = x.T @ x.conj()
    else:
        gram = np.ascontiguousarray(y @ y.conj().T)
        s0, s1 = gram.strides
        blocks = np.lib.stride_tricks.as_strided(
            gram, shape=(shifts, window, window), strides=(s0 + s1, s0, s1), writeable=False
        )
        r = blocks.sum(axis=0)
    return 0.5 * (r + r.conj()[::-1, ::-1])


def _real_rows(m: CArray) -> CArray:
    """Qᴴ M for the unitary Q = [[I, jI], [J, -jJ]]/√2 (a middle row √2/√2 for odd sizes), in O(size²):
    rows (M_top + J M_bottom)/√2, the middle row, -j (M_top - J M_bottom)/√2."""
    size = m.shape[0]
    half = size // 2
    top, bottom = m[:half], m[size - half :][::-1]
    parts = [(top + bottom) / math.sqrt(2.0), m[half : size - half], -1j * (top - bottom) / math.sqrt(2.0)]
    return np.concatenate(parts, axis=0)


def _from_real(v: Array) -> CArray:
    """Q V for real V: the eigenvectors of R from those of Qᴴ R Q."""
    size = v.shape[0]
    half = size // 2
    first, last = v[:half], v[size - half :]
    top = (first + 1j * last) / math.sqrt(2.0)
    bottom = ((first - 1j * last) / math.sqrt(2.0))[::-1]
    return np.concatenate([top, v[half : size - half].astype(complex), bottom], axis=0)


def covariance_eigh(r: CArray, vectors: bool = True) -> tuple[Array, CArray | None]:
    """Eigenvalues (ascending) and eigenvectors of a centro-Hermitian R (J conj(R) J = R) through
    the real symmetric Qᴴ R Q (unitary ESPRIT's transform: the same eigenvalues, eigenvectors Q
    times the real ones)."""
    real = np.real(_real_rows(_real_rows(r).conj().T).conj().T)
    real = 0.5 * (real + real.T)
    if not vectors:
        return scipy.linalg.eigvalsh(real), None
    lam, vec = scipy.linalg.eigh(real)
    return lam, _from_real(vec)


def noise_level(eigenvalues: Array) -> float:
    """λ_noise: the median of the lower half of the eigenvalues (ascending input) (step 3)."""
    return float(np.median(eigenvalues[: max(1, len(eigenvalues) // 2)]))


def _max_ratio(y: CArray, window: int) -> float:
    lam, _ = covariance_eigh(hankel_covariance(y, window), vectors=False)
    floor = noise_level(lam)
    return float(lam[-1] / floor) if floor > 0 else math.inf


def _laguerre_eigenvalues(p: int, dof: int, level: float, rng: np.random.Generator) -> Array:
    """The eigenvalues above ``level`` (at least the largest; descending) of a p × p complex
    Wishart W = X Xᴴ, X p × dof with CN(0, 1) entries, dof ≥ p, from the Dumitriu–Edelman
    bidiagonal model: W has the spectrum of B Bᵀ, B lower bidiagonal with B_ii² ~ Γ(dof - i, 1)
    and B_{i+1,i}² ~ Γ(p - 1 - i, 1)."""
    diag = np.sqrt(rng.standard_gamma(dof - np.arange(p)))
    sub = np.sqrt(rng.standard_gamma(p - 1 - np.arange(p - 1))) if p > 1 else np.empty(0)
    d = diag**2
    d[1:] += sub**2
    e = diag[:-1] * sub
    if p == 1:
        return d
    top = scipy.linalg.eigvalsh_tridiagonal(d, e, select="i", select_range=(p - 1, p - 1))
    if top[0] <= level:
        return top
    return scipy.linalg.eigvalsh_tridiagonal(d, e, select="v", select_range=(level, 2.0 * top[0]))[::-1]


def noise_only_statistics(
    subcarriers: int, columns: int, params: EspritParams, trials: int, rng: np.random.Generator
) -> Array:
    """Samples of T = λ_max(R) / λ_noise for noise-only observations (σ = 1).

    Exact in distribution without forming the N × N_R N_T noise matrix: its singular values are
    those of a complex Wishart matrix (:func:`_laguerre_eigenvalues`) and, for Gaussian noise,
    its left singular vectors are Haar-distributed and independent of them, so
    Y = U_{r_c} diag(s_{r_c}) is drawn with U_{r_c} the Q factor of an N × r_c Gaussian matrix.
    A noise-only observation yields ≥ 1 path exactly when T > κ.
    """
    n = subcarriers
    window = params.window_for(n)
    p, dof = min(n, columns), max(n, columns)
    edge = params.compression * (math.sqrt(n) + math.sqrt(columns))
    out = np.empty(trials)
    for i in range(trials):
        s = np.sqrt(np.maximum(_laguerre_eigenvalues(p, dof, edge**2, rng), 0.0))
        kept = max(1, int(np.count_nonzero(s > edge)))
        g = rng.standard_normal((n, kept, 2)) @ np.array([1.0, 1j])
        q, _ = np.linalg.qr(g)
        out[i] = _max_ratio(q * s[:kept], window)
    return out


def kept_column_statistics(
    subcarriers: int, kept: int, params: EspritParams, trials: int, rng: np.random.Generator
) -> Array:
    """Samples of T = λ_max(R) / λ_noise when the r_c = ``kept`` compressed columns hold white
    noise only: Y = W_r, N × r_c with CN(0, 1) entries.

    This is the noise that r_c kept columns carry whatever kept them: Y = H_m V_{r_c} with
    H_m = S + W, and for right singular vectors V_{r_c} set by the signal S (so independent of
    W to first order) W V_{r_c} is N × r_c white with σ² per entry (V_{r_c} orthonormal).  A
    spurious delay is a noise eigenvalue of R above κ λ_noise, so κ(r_c), the (1 − α) quantile of
    T, gives P(d ≥ 1 | Y = W_r) = α.  For r_c = 1 this is the distribution of
    :func:`noise_only_statistics` given one kept column (T is scale-free and a Gaussian column is
    a Haar direction times a norm).  A column kept at the noise edge by noise itself holds more
    noise (|s| ≈ σ(√N + √(N_R N_T)) against σ√N) than the white model gives it, so a step with
    such columns has a false-alarm rate above α (docs/phy.md §Estimator).
    """
    if kept < 1:
        raise ValueError(f"kept_column_statistics: kept {kept}, expected at least 1 column")
    window = params.window_for(subcarriers)
    out = np.empty(trials)
    for i in range(trials):
        y = rng.standard_normal((subcarriers, kept, 2)) @ np.array([1.0, 1j])
        out[i] = _max_ratio(y, window)
    return out


def calibrate_threshold(
    subcarriers: int,
    columns: int,
    params: EspritParams,
    rng: np.random.Generator,
    trials: int | None = None,
    kept: int | None = None,
) -> float:
    """κ such that P(d ≥ 1 | noise only) = α: the (1 - α) quantile of T over Monte Carlo draws.

    T (:func:`noise_only_statistics`, or :func:`kept_column_statistics` for ``kept`` columns) is
    scale-free, so κ depends on N, N_R N_T (or r_c) and the estimator's options but not on σ²,
    the spacing or the orientation of the arrays.

    Parameters
    ----------
    subcarriers : N.
    columns : N_R N_T.
    params : the estimator's options (α = ``params.false_alarm``).
    rng : the random stream.
    trials : draws; ``None`` is ``params.calibration_trials``.
    kept : r_c: calibrate on white noise in r_c kept columns; ``None``: on the noise-only
        observation.
    """
    trials = trials or params.calibration_trials
    if kept is None:
        t = noise_only_statistics(subcarriers, columns, params, trials, rng)
    else:
        t = kept_column_statistics(subcarriers, kept, params, trials, rng)
    return float(np.quantile(t, 1.0 - params.false_alarm))


_THRESHOLDS: dict[Key, float] = {}


def threshold_key(phy: PhyConfig, params: EspritParams, kept: int | None = None) -> Key:
    """What κ depends on: N, N_R N_T, L_τ, η, α, the trial count, the seed and, with
    ``params.kept_columns``, the kept column count r_c = ``kept`` (``None``: the noise-only
    observation's κ)."""
    n = phy.subcarriers
    return (
        n,
        phy.ue_array.elements * phy.bs_array.elements,
        params.window_for(n),
        params.compression,
        params.false_alarm,
        params.calibration_trials,
        params.calibration_seed,
        kept if params.kept_columns else None,
    )


def untabulated_threshold(key: Key, params: EspritParams) -> float:
    """κ of ``key`` (:func:`threshold_key`) by its Monte Carlo calibration, seeded from the key."""
    n, columns, *_, seed, kept = key
    return calibrate_threshold(n, columns, params, np.random.default_rng(seed), kept=kept)


def detection_threshold(phy: PhyConfig, params: EspritParams, kept: int | None = None) -> float:
    """κ for a configuration: ``params.threshold`` if given, else once per process and
    :func:`threshold_key` the shipped table's value (:mod:`~slam5g.phy.thresholds`, the default
    configuration) or its calibration (:func:`untabulated_threshold`), the same number either way."""
    if params.threshold is not None:
        return params.threshold
    key = threshold_key(phy, params, kept)
    if key not in _THRESHOLDS:
        shipped = tabulated_threshold(key)
        _THRESHOLDS[key] = shipped if shipped is not None else untabulated_threshold(key, params)
    return _THRESHOLDS[key]


# --- Step 4: TLS-ESPRIT in delay; step 8: unwrapping ---------------------------------------------


def tls_esprit(subspace: CArray) -> CArray:
    """The eigenvalues z of the TLS solution of U_s[1:] ≈ U_s[:-1] Ψ.

    With [U_1 U_2] = U Σ Vᴴ and V partitioned in d × d blocks, Ψ = -V_12 V_22⁻¹.

    Parameters
    ----------
    subspace : (L, d) signal subspace.

    Returns
    -------
    z : (d,) complex.
    """
    d = subspace.shape[1]
    stacked = np.hstack([subspace[:-1], subspace[1:]])
    _, _, vh = np.linalg.svd(stacked, full_matrices=False)
    v = vh.conj().T
    psi = -v[:d, d:] @ np.linalg.inv(v[d:, d:])
    return np.linalg.eigvals(psi)


def merge_delays(toa: Array, tolerance: float, period: float) -> Array:
    """Delays (modulo P) grouped into runs spanning at most ``tolerance`` [m], each run replaced by
    its mean.

    Greedy on the sorted delays, starting after the largest circular gap: a run starts at the
    first delay not yet grouped and takes every following delay within ``tolerance`` of that start
    (no chaining).  Keeps the signature least squares of step 5 well conditioned and states the
    estimator's delay resolution.
    """
    tau = np.sort(np.mod(np.asarray(toa, dtype=float), period))
    if len(tau) < 2:
        return tau
    gaps = np.diff(np.r_[tau, tau[0] + period])
    start = (int(np.argmax(gaps)) + 1) % len(tau)
    rolled = np.roll(tau, -start)
    rolled = rolled + period * (np.arange(len(tau)) >= len(tau) - start)
    means, first = [], 0
    for i in range(1, len(rolled) + 1):
        if i == len(rolled) or rolled[i] - rolled[first] > tolerance:
            means.append(rolled[first:i].mean())
            first = i
    return np.sort(np.mod(np.array(means), period))


def unwrap_delays(
    toa: Array, reference: float, margin: float, period: float
) -> tuple[Array, NDArray[np.int64]]:
    """τ ← τ_ref - m + mod(τ - τ_ref + m, P) and the number of periods k each delay moved.

    Parameters
    ----------
    toa : (K,) delays [m] (any representative modulo P).
    reference : τ_ref [m]; every path is placed in [τ_ref - m, τ_ref - m + P).
    margin : m [m].
    period : P = c/Δf [m].

    Returns
    -------
    toa : (K,) unwrapped [m].
    periods : (K,) k with toa_out = toa_in + k P.
    """
    toa = np.asarray(toa, dtype=float)
    out = reference - margin + np.mod(toa - reference + margin, period)
    return out, np.rint((out - toa) / period).astype(np.int64)


# --- Steps 5-6: spatial signatures and angles ----------------------------------------------------


def _axis_shift(array: ArrayConfig, vectors: CArray) -> list[CArray]:
    """Per URA axis, the LS shift operator Ψ_k (q × q) of q steering-vector combinations (M, q),
    or the identity for an axis with one element."""
    q = vectors.shape[1]
    grid = vectors.reshape(array.rows, array.cols, q)
    out = []
    for axis, size in ((0, array.rows), (1, array.cols)):
        if size < 2:
            out.append(np.eye(q, dtype=complex))
            continue
        first = np.take(grid, np.arange(size - 1), axis=axis).reshape(-1, q)
        second = np.take(grid, np.arange(1, size), axis=axis).reshape(-1, q)
        out.append(np.linalg.lstsq(first, second, rcond=None)[0])
    return out


def single_frequencies(array: ArrayConfig, vectors: CArray) -> Array:
    """ν (..., 2) of single steering vectors (..., M) by LS shift invariance on each axis:
    ν_k = ∠(Σ conj(J₁a) ⊙ J₂a) / (2π s), 0 on an axis with one element."""
    grid = vectors.reshape(*vectors.shape[:-1], array.rows, array.cols)
    nu = np.zeros((*vectors.shape[:-1], 2))
    if array.rows > 1:
        lag = np.sum(grid[..., 1:, :] * grid[..., :-1, :].conj(), axis=(-2, -1))
        nu[..., 0] = np.angle(lag) / (2 * np.pi * array.spacing)
    if array.cols > 1:
        lag = np.sum(grid[..., :, 1:] * grid[..., :, :-1].conj(), axis=(-2, -1))
        nu[..., 1] = np.angle(lag) / (2 * np.pi * array.spacing)
    return nu


def refine_frequency(array: ArrayConfig, x: CArray, nu: Array) -> Array:
    """One safeguarded Newton step on f(ν) = |a(ν)ᴴ x|², the single-path likelihood of a
    steering vector in white noise (concentrated over the gain), batched over ``...``.

    With e_r = exp(-j 2π c_rᵀ ν) x_r (c_r the element coordinates), γ = Σ_r e_r,
    ∂_k f = 2 Re(γ^* ∂_k γ) and ∂_km f = 2 Re(∂_m γ^* ∂_k γ + γ^* ∂_km γ).  The step is taken only
    where the Hessian is negative definite, and clipped to a quarter of the Rayleigh width
    1/(M_k s) per axis; an axis with one element stays where it is.

    Parameters
    ----------
    x : (..., M) data vectors.
    nu : (..., 2) current spatial frequencies.

    Returns
    -------
    nu : (..., 2) updated.
    """
    coords = element_coordinates(array)
    e = np.exp(-2j * np.pi * (nu @ coords.T)) * x  # (..., M)
    gamma = e.sum(axis=-1)
    d1 = (-2j * np.pi) * (e @ coords)  # (..., 2)
    d2 = (-4.0 * np.pi**2) * np.einsum("...r,rk,rm->...km", e, coords, coords)
    grad = 2.0 * np.real(np.conj(gamma)[..., None] * d1)
    hess = 2.0 * np.real(d1[..., :, None] * d1.conj()[..., None, :] + np.conj(gamma)[..., None, None] * d2)
    active = np.array([array.rows > 1, array.cols > 1])
    grad = np.where(active, grad, 0.0)
    hess = np.where(np.outer(active, active), hess, np.diag(np.where(active, 0.0, -1.0)))
    det = hess[..., 0, 0] * hess[..., 1, 1] - hess[..., 0, 1] * hess[..., 1, 0]
    ok = (hess[..., 0, 0] < 0) & (det > 0)
    safe = np.where(ok[..., None, None], hess, -np.eye(2))
    step = -np.linalg.solve(safe, grad[..., None])[..., 0]
    limit = 0.25 / (np.array([array.rows, array.cols]) * array.spacing)
    return nu + np.where(ok[..., None], np.clip(step, -limit, limit), 0.0)


def refine_paths(
    signatures: CArray,
    delay: NDArray[np.int64],
    nu_rx: Array,
    nu_tx: Array,
    gain: CArray,
    ue: ArrayConfig,
    bs: ArrayConfig,
    sweeps: int,
) -> tuple[Array, Array, CArray]:
    """Newton refinement of every path's (ν_R, ν_T) on its own part of its delay's signature
    (step 7).

    Path k at delay l sees S_k = S_l - Σ_{j at l, j ≠ k} g_j a_R,j a_T,jᴴ.  Each sweep takes one
    :func:`refine_frequency` step for all paths at the UE on
    S_k a_T,k = S_l a_T,k - Σ_{j≠k} g_j a_R,j (a_T,jᴴ a_T,k), one at the BS on
    S_kᴴ a_R,k = S_lᴴ a_R,k - Σ_{j≠k} g_j^* a_T,j (a_R,jᴴ a_R,k), then the least-squares gains of
    each delay.

    Parameters
    ----------
    signatures : (d, N_R, N_T) the delays' signatures.
    delay : (K,) each path's delay row, non-decreasing, every row used.
    nu_rx, nu_tx : (K, 2) initial spatial frequencies.
    gain : (K,) initial gains.
    sweeps : the number of sweeps.
    """
    nu_rx, nu_tx, gain = nu_rx.copy(), nu_tx.copy(), gain.copy()
    counts = np.bincount(delay, minlength=len(signatures))
    if np.any(np.diff(delay) < 0) or np.any(counts == 0):
        raise ValueError("refine_paths: expected the paths grouped by delay row, every row used")
    bounds = np.r_[0, np.cumsum(counts)]
    groups = [slice(int(a), int(b)) for a, b in itertools.pairwise(bounds)]

    def projections(first: CArray, second: CArray, conjugate: bool) -> CArray:
        """Per path, S_k b_k (UE side, first = a_T) or S_kᴴ b_k (BS side, first = a_R)."""
        out = np.empty((len(gain), second.shape[1]), dtype=complex)
        for l_, rows in enumerate(groups):
            s_l = signatures[l_].conj().T if conjugate else signatures[l_]
            x = first[rows] @ s_l.T  # (q, M): row k is S_l b_k
            if rows.stop - rows.start > 1:
                g = gain[rows].conj() if conjugate else gain[rows]
                cross = g[:, None] * (first[rows].conj() @ first[rows].T)  # g_j (b_jᴴ b_k)
                np.fill_diagonal(cross, 0.0)
                x -= cross.T @ second[rows]
            out[rows] = x
        return out

    for _ in range(sweeps):
        a_r = steering_from_frequencies(ue, nu_rx)
        a_t = steering_from_frequencies(bs, nu_tx)
        nu_rx = refine_frequency(ue, projections(a_t, a_r, conjugate=False), nu_rx)
        a_r = steering_from_frequencies(ue, nu_rx)
        nu_tx = refine_frequency(bs, projections(a_r, a_t, conjugate=True), nu_tx)
        a_t = steering_from_frequencies(bs, nu_tx)
        for l_, rows in enumerate(groups):
            gain[rows] = _gains(signatures[l_], a_r[rows], a_t[rows])
    return nu_rx, nu_tx, gain


@dataclass(frozen=True, eq=False)
class SpatialProjections:
    """Every path's spatial projection of the observation (the data of the delay refinement).

    Attributes
    ----------
    z : (N, K) z_k = H_m conj(b_k), b_k = a_R,k ⊗ conj(a_T,k) the path's spatial atom.
    rho : (K, K) ρ_jk = b_jᵀ conj(b_k) = (a_R,kᴴ a_R,j)(a_T,jᴴ a_T,k), so z_k = Σ_j g_j ρ_jk d(τ_j) + noise.
    a_r, a_t : (K, N_R), (K, N_T) the steering vectors.
    """

    z: CArray
    rho: CArray
    a_r: CArray
    a_t: CArray

    @classmethod
    def of(cls, h_m: CArray, nu_rx: Array, nu_tx: Array, phy: PhyConfig) -> SpatialProjections:
        a_r = steering_from_frequencies(phy.ue_array, nu_rx)
        a_t = steering_from_frequencies(phy.bs_array, nu_tx)
        atoms = (a_r[:, :, None] * a_t.conj()[:, None, :]).reshape(len(nu_rx), -1)
        rho = (a_r.conj() @ a_r.T).T * (a_t.conj() @ a_t.T)
        return cls(h_m @ atoms.conj().T, rho, a_r, a_t)

    def select(self, keep: NDArray[np.int64]) -> SpatialProjections:
        return SpatialProjections(
            self.z[:, keep], self.rho[np.ix_(keep, keep)], self.a_r[keep], self.a_t[keep]
        )


def refine_delays(
    data: SpatialProjections, toa: Array, gain: CArray, phy: PhyConfig, iterations: int
) -> tuple[Array, CArray]:
    """Newton refinement of every path's delay on its own spatial projection, then the joint
    least-squares gains of all paths (step 7).

    Each iteration cancels the other paths from path k's projection,
    ỹ_k = z_k - Σ_{j≠k} g_j ρ_jk d(τ_j), and takes one Newton step on f(τ) = |d(τ)ᴴ ỹ_k|² (only
    where f'' < 0, clipped to c/(2B); where f'' ≥ 0, a step of c/(4B) along f'); the gains are
    then re-solved (:func:`joint_gains`).

    Parameters
    ----------
    data : the paths' spatial projections.
    toa : (K,) delays [m] (only their value modulo P matters).
    gain : (K,) gains.
    iterations : Newton steps.

    Returns
    -------
    toa : (K,) refined [m].
    gain : (K,) least-squares gains.
    """
    period = phy.unambiguous_delay
    n = (np.arange(phy.subcarriers) - (phy.subcarriers - 1) / 2) * (2 * np.pi / period)
    limit = 0.5 * period / phy.subcarriers
    toa = np.asarray(toa, dtype=float).copy()
    for _ in range(iterations):
        d = delay_response(phy, toa)  # (N, K)
        weighted = gain[:, None] * data.rho  # g_j ρ_jk
        own = data.z - d @ weighted + d * np.diag(weighted)
        e = d.conj() * own
        gamma = e.sum(axis=0)
        d1 = (1j * n) @ e
        d2 = -(n**2) @ e
        f1 = 2.0 * np.real(np.conj(gamma) * d1)
        f2 = 2.0 * np.real(np.abs(d1) ** 2 + np.conj(gamma) * d2)
        # Newton where f is concave, else a step of c/(4B) uphill (out of a lobe's flank)
        step = np.where(f2 < 0, -f1 / np.where(f2 < 0, f2, -1.0), 0.5 * limit * np.sign(f1))
        toa = toa + np.clip(step, -limit, limit)
        gain = joint_gains(data, toa, phy)
    return toa, gain


def joint_gains(data: SpatialProjections, toa: Array, phy: PhyConfig) -> CArray:
    """The least-squares gains of all K paths: Γ g = c with
    Γ_jk = (d_jᴴ d_k)(a_R,jᴴ a_R,k)(a_T,kᴴ a_T,j) and c_k = d_kᴴ z_k (minimum norm if singular)."""
    d = delay_response(phy, toa)
    normal = (d.conj().T @ d) * (data.a_r.conj() @ data.a_r.T) * (data.a_t @ data.a_t.conj().T)
    rhs = np.einsum("nk,nk->k", d.conj(), data.z)
    return _solve_normal(normal, rhs)


def _solve_normal(normal: CArray, rhs: CArray) -> CArray:
    """Γ g = c for a Hermitian positive semi-definite Γ: Cholesky with a relative ridge of 1e-10
    (near-collinear atoms), falling back to the minimum-norm least-squares solution."""
    ridge = 1e-10 * float(np.max(np.real(np.diag(normal)), initial=0.0))
    try:
        return scipy.linalg.solve(normal + ridge * np.eye(len(rhs)), rhs, assume_a="pos")
    except (np.linalg.LinAlgError, ValueError):
        return np.linalg.lstsq(normal, rhs, rcond=None)[0]


def duplicates(
    toa: Array, nu_rx: Array, nu_tx: Array, gain: CArray, phy: PhyConfig, resolution: float
) -> NDArray[np.int64]:
    """The paths to keep when two estimates describe one path: closer than ``resolution`` c/B in
    delay and than half a Rayleigh width 1/(2 M_k s) on every axis of both arrays.  Greedy from
    the strongest; the weaker of a pair is dropped.

    Returns
    -------
    keep : the kept rows, ascending.
    """
    period = phy.unambiguous_delay
    tol_tau = resolution * period / phy.subcarriers
    tol_r = 0.5 / (np.array([phy.ue_array.rows, phy.ue_array.cols]) * phy.ue_array.spacing)
    tol_t = 0.5 / (np.array([phy.bs_array.rows, phy.bs_array.cols]) * phy.bs_array.spacing)
    dtau = np.abs(np.mod(toa[:, None] - toa[None, :] + period / 2, period) - period / 2)
    close = (
        (dtau < tol_tau)
        & np.all(np.abs(nu_rx[:, None, :] - nu_rx[None, :, :]) < tol_r, axis=-1)
        & np.all(np.abs(nu_tx[:, None, :] - nu_tx[None, :, :]) < tol_t, axis=-1)
    )
    kept: list[int] = []
    for i in np.argsort(-np.abs(gain), kind="stable"):
        if not any(close[i, j] for j in kept):
            kept.append(int(i))
    return np.sort(np.array(kept, dtype=np.int64))


def _gains(signature: CArray, a_r: CArray, a_t: CArray) -> CArray:
    """Least-squares g of S ≈ Σ_i g_i a_R,i a_T,iᴴ, for steering vectors (q, N_R) and (q, N_T)."""
    n_r, n_t = signature.shape
    if len(a_r) == 1:
        return np.array([a_r[0].conj() @ signature @ a_t[0] / (n_r * n_t)])
    # normal equations of the separable atoms: <atom_i, atom_j> = (a_R,iᴴ a_R,j)(a_T,jᴴ a_T,i)
    normal = (a_r.conj() @ a_r.T) * (a_t @ a_t.conj().T)
    rhs = np.einsum("qr,rt,qt->q", a_r.conj(), signature, a_t)
    return _solve_normal(normal, rhs)


def signature_paths(
    signature: CArray,
    noise_std: float,
    ue: ArrayConfig,
    bs: ArrayConfig,
    split: float,
    max_paths: int,
    svd: tuple[CArray, Array, CArray] | None = None,
) -> tuple[Array, Array, CArray]:
    """The paths in one delay's spatial signature S (N_R × N_T) (steps 5-6).

    Parameters
    ----------
    signature : S, ≈ Σ g a_R a_Tᴴ plus CN(0, σ_l²) noise per entry.
    noise_std : σ_l.
    ue, bs : the arrays.
    split : ρ of the rank test.
    max_paths : cap on q.
    svd : ``np.linalg.svd(signature)`` if already computed.

    Returns
    -------
    nu_rx, nu_tx : (q, 2) spatial frequencies.
    gain : (q,) least-squares gains.
    """
    n_r, n_t = signature.shape
    u, s, vh = np.linalg.svd(signature) if svd is None else svd
    edge = split * noise_std * (math.sqrt(n_r) + math.sqrt(n_t))
    shifted = [n_r - n_r // size for size in (ue.rows, ue.cols) if size > 1]
    cap = max(1, min([max_paths, n_r, n_t, *shifted]))
    q = min(cap, 1 + int(np.count_nonzero(s[1:] > edge)))
    if q == 1:
        nu_rx = single_frequencies(ue, u[:, 0])[None]
        nu_tx = single_frequencies(bs, vh[0].conj())[None]
    else:
        psi = _axis_shift(ue, u[:, :q])
        _, e = np.linalg.eig(psi[0] + PAIRING * psi[1])
        e_inv = np.linalg.inv(e)
        nu_rx = np.stack([np.angle(np.diag(e_inv @ p @ e)) / (2 * np.pi * ue.spacing) for p in psi], axis=-1)
        if ue.rows < 2:
            nu_rx[:, 0] = 0.0
        if ue.cols < 2:
            nu_rx[:, 1] = 0.0
        rows_t = (e_inv * s[:q]) @ vh[:q]  # row i ∝ g_i a_T,iᴴ
        nu_tx = single_frequencies(bs, rows_t.conj())
    gain = _gains(signature, steering_from_frequencies(ue, nu_rx), steering_from_frequencies(bs, nu_tx))
    return nu_rx, nu_tx, gain


# --- The estimator ---------------------------------------------------------------------------------


def estimate_paths(
    h: CArray,
    phy: PhyConfig,
    params: EspritParams | None = None,
    reference: float | None = None,
    noise_variance: float | None = None,
) -> EstimatedPaths:
    """The paths in an observed channel tensor (module docstring; docs/phy.md §Estimator).

    Parameters
    ----------
    h : (N, N_R, N_T) observed channel tensor H̃.
    phy : the radio configuration (grid, arrays, σ²).
    params : the estimator's options; ``None`` is the default :class:`EspritParams`.
    reference : τ_ref [m] for unwrapping (e.g. the predicted clock bias, below every TOA); ``None``
        takes the strongest detected path's wrapped delay in [0, P) as its TOA.
    noise_variance : σ² if it differs from ``phy.noise_variance``.

    Returns
    -------
    EstimatedPaths, sorted by TOA.
    """
    params = EspritParams() if params is None else params
    h = np.asarray(h, dtype=complex)
    n, n_r, n_t = phy.subcarriers, phy.ue_array.elements, phy.bs_array.elements
    if h.shape != (n, n_r, n_t):
        raise ValueError(f"estimate_paths: H has shape {h.shape}, expected {(n, n_r, n_t)}")
    sigma2 = phy.noise_variance if noise_variance is None else float(noise_variance)
    period = phy.unambiguous_delay
    window = params.window_for(n)
    h_m = h.reshape(n, n_r * n_t)

    # 1-3: compression, Hankel covariance, order
    lam_g, vec_g = scipy.linalg.eigh(gram_matrix(h_m))
    y = compressed_columns(lam_g, vec_g, sigma2, n_r * n_t, params.compression)
    lam, vec = covariance_eigh(hankel_covariance(y, window))
    floor = noise_level(lam)
    if not floor > 0:
        return EstimatedPaths.empty()
    kappa = detection_threshold(phy, params, y.shape[1])
    d = min(params.order_cap(window), int(np.count_nonzero(lam > kappa * floor)))
    if d == 0:
        return EstimatedPaths.empty()

    # 4: delays modulo P, merged to the resolution
    z = tls_esprit(vec[:, ::-1][:, :d])
    tau = np.mod(-np.angle(z) / (2 * np.pi) * period, period)
    tau = merge_delays(tau, params.resolution * period / n, period)
    d = len(tau)

    # 5-6: spatial signatures, rank test, angles, gains
    a_tau = delay_response(phy, tau)
    gram = a_tau.conj().T @ a_tau
    signatures = scipy.linalg.solve(gram, a_tau.conj().T @ h_m, assume_a="her").reshape(d, n_r, n_t)
    noise_std = np.sqrt(sigma2 * np.maximum(np.real(np.diag(np.linalg.inv(gram))), 0.0))
    u, s, vh = np.linalg.svd(signatures)
    nu_rx, nu_tx, gain = [], [], []
    for l_ in range(d):
        r, t, g = signature_paths(
            signatures[l_],
            float(noise_std[l_]),
            phy.ue_array,
            phy.bs_array,
            params.split,
            params.max_per_delay,
            svd=(u[l_], s[l_], vh[l_]),
        )
        nu_rx.append(r)
        nu_tx.append(t)
        gain.append(g)
    rows = np.concatenate([np.full(len(g), l_) for l_, g in enumerate(gain)])
    tau_all = tau[rows]
    g_all = np.concatenate(gain)
    nu_r, nu_t = np.concatenate(nu_rx), np.concatenate(nu_tx)
    # 7: refinement, duplicates
    if params.refine > 0:
        nu_r, nu_t, g_all = refine_paths(
            signatures, rows, nu_r, nu_t, g_all, phy.ue_array, phy.bs_array, params.refine
        )
        data = SpatialProjections.of(h_m, nu_r, nu_t, phy)
        tau_all, g_all = refine_delays(data, tau_all, g_all, phy, params.refine)
        keep = duplicates(tau_all, nu_r, nu_t, g_all, phy, params.resolution)
        if len(keep) < len(tau_all):
            tau_all, nu_r, nu_t, data = tau_all[keep], nu_r[keep], nu_t[keep], data.select(keep)
            tau_all, g_all = refine_delays(data, tau_all, g_all[keep], phy, params.refine)

    # 8: unwrapping (the centred phase flips the gain's sign by (-1)^{(N-1) k}, k counted from the
    # delays the gains were fitted with)
    if reference is None:
        ref = float(np.mod(tau_all[np.argmax(np.abs(g_all))], period))
    else:
        ref = float(reference)
    tau_all, periods = unwrap_delays(tau_all, ref, params.margin, period)
    g_all = g_all * np.where((periods * (n - 1)) % 2 == 0, 1.0, -1.0)

    if params.delay_crb is not None:  # the SNR at which the delay bound is delay_crb c/B
        floor_snr = delay_snr(phy, params.delay_crb * SPEED_OF_LIGHT / phy.bandwidth)
        strong = np.abs(g_all) ** 2 * (n * n_r * n_t) / sigma2 >= floor_snr
        tau_all, nu_r, nu_t, g_all = tau_all[strong], nu_r[strong], nu_t[strong], g_all[strong]
    order = np.argsort(tau_all, kind="stable")
    aoa_az, aoa_el = angles(phy.ue_array, nu_r[order])
    aod_az, aod_el = angles(phy.bs_array, nu_t[order])
    return EstimatedPaths(
        toa=tau_all[order],
        aoa_az=aoa_az,
        aoa_el=aoa_el,
        aod_az=aod_az,
        aod_el=aod_el,
        gain=g_all[order],
        nu_rx=nu_r[order],
        nu_tx=nu_t[order],
    )
