"""The Cramér–Rao bound of one path in the observed channel tensor (docs/phy.md §Single-path bound).

Observation H̃[n, r, t] = μ[n, r, t] + w, w ~ CN(0, σ²) i.i.d., with the single-path model of
docs/phy.md §Signal,

.. math:: \\mu[n, r, t] = g\\, e^{-j 2\\pi n' \\tau / P}
          \\, e^{j 2\\pi s_R (i'_r \\nu_{R,1} + j'_r \\nu_{R,2})}
          \\, e^{-j 2\\pi s_T (i'_t \\nu_{T,1} + j'_t \\nu_{T,2})},

parameters θ = (τ, ν_R,1, ν_R,2, ν_T,1, ν_T,2, Re g, Im g) and the Fisher information
F = (2/σ²) Re(Jᴴ J), J = ∂vec μ/∂θ.  With centred indices (Σ n' = Σ i' = Σ j' = 0) every cross
term vanishes, F is diagonal and, with SNR_int = |g|² N N_R N_T / σ²,

.. math:: \\operatorname{var}\\tau \\ge \\Big(\\frac{P}{2\\pi}\\Big)^2 \\frac{6}{\\mathrm{SNR_{int}}(N^2-1)},
          \\qquad
          \\operatorname{var}\\nu_{k} \\ge \\frac{6}{(2\\pi s)^2\\, \\mathrm{SNR_{int}}\\,(M_k^2-1)},

with P = c/Δf [m], s the array's spacing [wavelengths] and M_k its element count along axis k
(rows for ν_1, cols for ν_2); var Re g = var Im g ≥ σ²/(2 N N_R N_T).  Angles follow through the
Jacobian J_ν = ∂ν/∂(az, el): cov(az, el) ≥ J_ν⁻¹ diag(var ν) J_ν⁻ᵀ.  An axis with one element
has an infinite bound for its frequency.

:func:`fisher_information` builds F by brute force from analytic derivatives of the full model
(element positions, directions, the (az, el) or ν parametrisation): the oracle of the closed
form.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from slam5g.model.geometry import unit_vector
from slam5g.phy.array import direction, frequencies_of_angles, steering
from slam5g.phy.config import ArrayConfig, PhyConfig
from slam5g.phy.signal import centred_subcarriers

Array = NDArray[np.float64]

#: Parameter orders of :func:`fisher_information`.
FREQUENCY_PARAMETERS = ("toa", "nu_rx_1", "nu_rx_2", "nu_tx_1", "nu_tx_2", "gain_re", "gain_im")
ANGLE_PARAMETERS = ("toa", "aoa_az", "aoa_el", "aod_az", "aod_el", "gain_re", "gain_im")


def integrated_snr(phy: PhyConfig, gain: ArrayLike) -> Array:
    """SNR_int = |g|² N N_R N_T / σ² [1] of paths with complex gains ``gain`` (...)."""
    cells = phy.subcarriers * phy.ue_array.elements * phy.bs_array.elements
    return np.abs(np.asarray(gain)) ** 2 * cells / phy.noise_variance


def delay_std(phy: PhyConfig, snr: ArrayLike) -> Array:
    """The bound std of τ [m] of one path at integrated SNR ``snr`` (...): (P/2π) √(6/(SNR_int
    (N² − 1))) (module docstring); infinite at SNR 0."""
    snr = np.asarray(snr, dtype=float)
    with np.errstate(divide="ignore"):
        return phy.unambiguous_delay / (2 * np.pi) * np.sqrt(6.0 / (snr * (phy.subcarriers**2 - 1)))


def delay_snr(phy: PhyConfig, std: float) -> float:
    """The integrated SNR [1] at which :func:`delay_std` is ``std`` [m]."""
    return (phy.unambiguous_delay / (2 * np.pi * std)) ** 2 * 6.0 / (phy.subcarriers**2 - 1)


def _frequency_variance(array: ArrayConfig, snr: Array) -> Array:
    """(..., 2) bound on var ν_1, var ν_2 of one URA at integrated SNR ``snr``."""
    m = np.array([array.rows, array.cols], dtype=float)
    info = snr[..., None] * (2 * np.pi * array.spacing) ** 2 * (m**2 - 1) / 6.0
    with np.errstate(divide="ignore"):
        return np.where(info > 0, 1.0 / np.where(info > 0, info, 1.0), np.inf)


def _angle_covariance(array: ArrayConfig, az: ArrayLike, el: ArrayLike, var_nu: Array) -> Array:
    """(..., 2, 2) J_ν⁻¹ diag(var ν) J_ν⁻ᵀ; infinite where J_ν is singular."""
    _, jac = frequencies_of_angles(array, az, el)
    det = jac[..., 0, 0] * jac[..., 1, 1] - jac[..., 0, 1] * jac[..., 1, 0]
    adj = np.empty_like(jac)
    adj[..., 0, 0] = jac[..., 1, 1]
    adj[..., 1, 1] = jac[..., 0, 0]
    adj[..., 0, 1] = -jac[..., 0, 1]
    adj[..., 1, 0] = -jac[..., 1, 0]
    with np.errstate(divide="ignore", invalid="ignore"):
        inv = adj / det[..., None, None]
        cov = np.einsum("...ik,...k,...jk->...ij", inv, var_nu, inv)
    return np.where(np.isfinite(cov) & (det[..., None, None] != 0), cov, np.inf)


@dataclass(frozen=True, eq=False)
class SinglePathBound:
    """The closed-form single-path CRB (broadcast over the paths' shape ``...``).

    Attributes
    ----------
    snr : (...) SNR_int [1].
    toa : (...) bound on var τ [m²].
    nu_rx, nu_tx : (..., 2) bounds on var ν_1, var ν_2 at the UE and at the BS [1].
    aoa, aod : (..., 2, 2) bounds on cov(az, el) at the UE and at the BS [rad²].
    gain : (...) bound on var Re g = var Im g [1].
    """

    snr: Array
    toa: Array
    nu_rx: Array
    nu_tx: Array
    aoa: Array
    aod: Array
    gain: Array

    @property
    def std_z(self) -> Array:
        """(..., 5) bound standard deviations of [τ, θ_az, θ_el, φ_az, φ_el] (m, rad)."""
        parts = [
            self.toa,
            self.aoa[..., 0, 0],
            self.aoa[..., 1, 1],
            self.aod[..., 0, 0],
            self.aod[..., 1, 1],
        ]
        return np.sqrt(np.stack(parts, axis=-1))


def single_path_crb(
    phy: PhyConfig,
    gain: ArrayLike,
    aoa_az: ArrayLike,
    aoa_el: ArrayLike,
    aod_az: ArrayLike,
    aod_el: ArrayLike,
) -> SinglePathBound:
    """The closed-form CRB of one path (module docstring; docs/phy.md §Single-path bound),
    broadcast over the shapes of all five inputs.

    Parameters
    ----------
    phy : the radio configuration (σ², the grid and both arrays).
    gain : (...) complex gain g (only |g| enters).
    aoa_az, aoa_el : (...) the AOA in the vehicle frame [rad] (for the angle bounds).
    aod_az, aod_el : (...) the AOD in the world frame [rad].
    """
    gain, aoa_az, aoa_el, aod_az, aod_el = np.broadcast_arrays(
        np.asarray(gain), *(np.asarray(a, dtype=float) for a in (aoa_az, aoa_el, aod_az, aod_el))
    )
    snr = np.asarray(integrated_snr(phy, gain), dtype=float)
    n = phy.subcarriers
    toa = delay_std(phy, snr) ** 2
    nu_rx = _frequency_variance(phy.ue_array, snr)
    nu_tx = _frequency_variance(phy.bs_array, snr)
    cells = n * phy.ue_array.elements * phy.bs_array.elements
    return SinglePathBound(
        snr=snr,
        toa=toa,
        nu_rx=nu_rx,
        nu_tx=nu_tx,
        aoa=_angle_covariance(phy.ue_array, aoa_az, aoa_el, nu_rx),
        aod=_angle_covariance(phy.bs_array, aod_az, aod_el, nu_tx),
        gain=np.broadcast_to(phy.noise_variance / (2.0 * cells), snr.shape).copy(),
    )


def _direction_derivatives(
    array: ArrayConfig, first: float, second: float, parameters: str
) -> tuple[Array, Array]:
    """The unit direction of a parameter pair and its (3, 2) derivative, by the full model."""
    if parameters == "angles":
        d, dd = unit_vector(first, second)
        return d, dd
    nu = np.array([first, second], dtype=float)
    a = np.asarray(array.axes, dtype=float)
    b = np.asarray(array.boresight, dtype=float)
    w = np.sqrt(1.0 - nu @ nu)
    if not w > 0:
        raise ValueError(f"fisher_information: |ν| = {np.linalg.norm(nu)}, expected < 1")
    # d = ν_1 a_1 + ν_2 a_2 + sqrt(1 - |ν|²) b
    return direction(array, nu), a.T - np.outer(b, nu / w)


def fisher_information(
    phy: PhyConfig,
    gain: complex,
    toa: float,
    rx: tuple[float, float],
    tx: tuple[float, float],
    parameters: str = "frequencies",
) -> Array:
    """The (7, 7) Fisher information of one path, by brute force over every tensor entry.

    F = (2/σ²) Re(Jᴴ J) with J (N N_R N_T, 7) the analytic derivatives of the full model μ:
    ∂μ/∂τ = -j 2π n'/P μ; ∂μ/∂x = j 2π (p_rᵀ ∂d_R/∂x) μ at the UE and -j 2π (p_tᵀ ∂d_T/∂x) μ at
    the BS, with p the element positions [wavelengths] and d the unit direction of the pair x
    (unit_vector(az, el), or ν_1 a_1 + ν_2 a_2 + sqrt(1-|ν|²) b); ∂μ/∂Re g = μ/g, ∂μ/∂Im g = jμ/g.

    Parameters
    ----------
    phy : the radio configuration.
    gain : g.
    toa : τ [m].
    rx, tx : the UE's and the BS's parameter pair: (ν_1, ν_2) with ``parameters="frequencies"``,
        (az, el) [rad] with ``parameters="angles"``.
    parameters : ``"frequencies"`` (order :data:`FREQUENCY_PARAMETERS`) or ``"angles"``
        (:data:`ANGLE_PARAMETERS`).

    Returns
    -------
    F : (7, 7) in the units of the parameters' inverse products.
    """
    if parameters not in ("frequencies", "angles"):
        raise ValueError(f"fisher_information: parameters {parameters!r}, expected 'frequencies' or 'angles'")
    d_r, dd_r = _direction_derivatives(phy.ue_array, rx[0], rx[1], parameters)
    d_t, dd_t = _direction_derivatives(phy.bs_array, tx[0], tx[1], parameters)
    p_r, p_t = phy.ue_array.positions(), phy.bs_array.positions()
    a_r, a_t = steering(phy.ue_array, d_r), steering(phy.bs_array, d_t)
    n = centred_subcarriers(phy)
    delay = np.exp(-2j * np.pi * n * toa / phy.unambiguous_delay)
    unit = delay[:, None, None] * a_r[None, :, None] * a_t.conj()[None, None, :]  # μ / g
    mu = gain * unit
    phase_r = 2j * np.pi * (p_r @ dd_r)  # (N_R, 2)
    phase_t = -2j * np.pi * (p_t @ dd_t)  # (N_T, 2)
    columns = [
        (-2j * np.pi * n / phy.unambiguous_delay)[:, None, None] * mu,
        phase_r[None, :, None, 0] * mu,
        phase_r[None, :, None, 1] * mu,
        phase_t[None, None, :, 0] * mu,
        phase_t[None, None, :, 1] * mu,
        unit,
        1j * unit,
    ]
    jac = np.stack([c.ravel() for c in columns], axis=-1)
    return 2.0 / phy.noise_variance * np.real(jac.conj().T @ jac)
