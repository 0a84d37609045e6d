"""The OFDM/MIMO observation: the channel tensor of a path set and its noisy observation
(docs/phy.md §Signal; paper eq. (1), label ``reveivedsignal``).

Model.  With subcarrier n ∈ {0, …, N-1}, centred index n' = n - (N-1)/2, P = c/Δf the
unambiguous delay, and the steering vectors of :mod:`slam5g.phy.array`,

.. math:: H[n] = \\sum_l g_l\\, e^{-j 2\\pi n' \\tau_l / P}\\, a_R(d_{R,l})\\, a_T(d_{T,l})^H
          \\in \\mathbb{C}^{N_R \\times N_T},

where τ_l is the path's TOA in metres (clock bias included), d_{R,l} = u(θ_az, θ_el) in the
vehicle frame (the direction the path arrives from) and d_{T,l} = u(φ_az, φ_el) in the world
frame (the departure direction).  Because n' is centred, a delay shifted by P changes the
model by the factor (-1)^{N-1} (docs/phy.md §Estimator, unwrapping).

The observation is the sufficient statistic of the BS's averaged unitary DFT beam sweep with a
fully digital UE: H̃ = H + W with W ~ CN(0, σ² I) i.i.d. per entry, σ² = ``phy.noise_variance``.

Neglected, on purpose: inter-symbol interference (a perfect cyclic prefix: per-subcarrier flat
channels), beam squint (the manifold at f_c for every subcarrier) and Doppler within a step (a
static channel over the sweep).
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from slam5g.model.geometry import unit_vector
from slam5g.phy.array import steering
from slam5g.phy.config import PhyConfig
from slam5g.phy.paths import PathSet

Array = NDArray[np.float64]
CArray = NDArray[np.complex128]

#: Upper bound on the left GEMM factor of one chunk of subcarriers [bytes].
CHUNK_BYTES = 1 << 24


def centred_subcarriers(phy: PhyConfig) -> Array:
    """(N,) centred subcarrier indices n' = n - (N-1)/2."""
    return np.arange(phy.subcarriers) - (phy.subcarriers - 1) / 2


def delay_response(phy: PhyConfig, toa: NDArray[np.float64]) -> CArray:
    """(N, L) frequency responses exp(-j 2π n' τ_l / P) of delays τ_l [m], P = c/Δf."""
    tau = np.asarray(toa, dtype=float) / phy.unambiguous_delay
    return np.exp(-2j * np.pi * np.outer(centred_subcarriers(phy), tau))


def channel_tensor(paths: PathSet, phy: PhyConfig, chunk_bytes: int = CHUNK_BYTES) -> CArray:
    """The noiseless channel tensor H (N, N_R, N_T) of a path set.

    Computed as one GEMM per chunk of subcarriers: with D[n, l] = exp(-j 2π n' τ_l / P),
    H[n] reshaped to (N_R, N_T) is (D[n] ⊙ A_R) (g ⊙ A_T)^H, i.e. the (n_chunk N_R × L) matrix
    [D[n, l] a_R[r, l]] times the (L × N_T) matrix [g_l conj(a_T[t, l])]; ``chunk_bytes`` bounds
    the left factor.  Cost N N_R N_T L complex multiply-adds.

    Parameters
    ----------
    paths : L paths; AOA in the vehicle frame, AOD in the world frame, TOA [m].
    phy : the radio configuration (grid and arrays).
    chunk_bytes : memory bound of one chunk's left factor [bytes].

    Returns
    -------
    H : (N, N_R, N_T) complex128.
    """
    n_sub = phy.subcarriers
    n_r, n_t = phy.ue_array.elements, phy.bs_array.elements
    h = np.zeros((n_sub, n_r, n_t), dtype=complex)
    n_paths = len(paths)
    if n_paths == 0:
        return h
    d_r, _ = unit_vector(paths.aoa_az, paths.aoa_el)
    d_t, _ = unit_vector(paths.aod_az, paths.aod_el)
    a_r = steering(phy.ue_array, d_r).T  # (N_R, L)
    right = np.asarray(paths.gain, dtype=complex)[:, None] * steering(phy.bs_array, d_t).conj()  # (L, N_T)
    tau = np.asarray(paths.toa, dtype=float) / phy.unambiguous_delay
    centred = centred_subcarriers(phy)
    per_chunk = max(1, int(chunk_bytes) // (16 * n_r * n_paths))
    for start in range(0, n_sub, per_chunk):
        stop = min(n_sub, start + per_chunk)
        phase = np.exp(-2j * np.pi * np.outer(centred[start:stop], tau))  # (n, L)
        left = phase[:, None, :] * a_r[None, :, :]  # (n, N_R, L)
        h[start:stop] = (left.reshape(-1, n_paths) @ right).reshape(stop - start, n_r, n_t)
    return h


def observe(h: CArray, phy: PhyConfig, rng: np.random.Generator) -> CArray:
    """The observed channel tensor H̃ = H + W, W ~ CN(0, σ²) i.i.d. per entry.

    σ² = ``phy.noise_variance`` = N_0 Δf N / (P_T R): the per-subcarrier noise N_0 Δf against the
    per-subcarrier power P_T/N, averaged over the R sweeps of a unitary beam codebook
    (docs/phy.md §Signal).  The per-symbol received signal is never formed.

    Parameters
    ----------
    h : (N, N_R, N_T) noiseless channel tensor.
    rng : the random stream.

    Returns
    -------
    H̃ : (N, N_R, N_T) complex128.
    """
    h = np.asarray(h, dtype=complex)
    scale = np.sqrt(phy.noise_variance / 2.0)
    noise = rng.standard_normal((2, *h.shape))
    return h + scale * (noise[0] + 1j * noise[1])
