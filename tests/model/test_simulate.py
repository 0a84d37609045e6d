"""The simulator against the distributions it claims (docs/likelihood.md), checked with the independent
reference model of ``support`` on scenarios nothing was tuned on."""

from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
from scipy import stats
from support import reference_diffuse_distance, reference_los, reference_scatter, reference_surface

from slam5g.model.environment import scatterer_visible, signed_distance
from slam5g.model.geometry import wrap_channel
from slam5g.model.likelihood import TABLE_I
from slam5g.model.measurements import parse_source
from slam5g.model.scenario import read_scenario
from slam5g.model.simulate import SimulatorParams, diffuse_paths, seed_stream, simulate

ROOT = Path(__file__).resolve().parents[2]
SCENARIOS = {
    "paper": ROOT / "slam5g" / "scenarios" / "paper.toml",
    "kim2020": ROOT / "slam5g" / "scenarios" / "kim2020.toml",
    **{p.stem: p for p in sorted((ROOT / "tests" / "data" / "scenarios").glob("*.toml"))},
}


def collect(m, scenario):
    """Per type: cluster sizes, first-path residuals (reference h), d̂ of diffuse paths (reference)."""
    bs = scenario.bs
    out = {t: {"sizes": [], "residuals": [], "d": []} for t in ("BS", "SM", "MR", "VR", "SP")}
    landmarks = m.landmarks
    for step, state in zip(m.steps, m.states, strict=True):
        for c in step.clusters:
            kind, j = parse_source(c.source)
            if kind == "clutter":
                continue
            rec = out[kind]
            rec["sizes"].append(c.size)
            assert np.all(np.diff(c.paths[:, 0]) >= 0), "paths sorted by TOA"
            if kind == "BS":
                h = reference_los(state, bs)
            elif kind == "SP":
                h = reference_scatter(landmarks[j][1], state, bs)
            else:
                h = reference_surface(landmarks[j][1], state, bs)
            rec["residuals"].append(wrap_channel(c.paths[0] - h))
            if kind in ("MR", "VR"):
                rec["d"] += [reference_diffuse_distance(z, state, landmarks[j][1], bs) for z in c.paths[1:]]
    return {t: {k: np.asarray(v) for k, v in rec.items()} for t, rec in out.items()}


class Pooled:
    """The steps of several seeds of one scenario, pooled (truth trajectory per step)."""

    def __init__(self, runs):
        self.steps = [s for m in runs for s in m.steps]
        self.states = np.vstack([m.truth.trajectory[[s.k - 1 for s in m.steps]] for m in runs])
        self.landmarks = runs[0].truth.landmarks


@pytest.fixture(scope="module", params=sorted(SCENARIOS))
def simulated(request):
    """30 seeds (1200 steps) of a scenario, each as it is."""
    scenario = read_scenario(SCENARIOS[request.param])
    m = Pooled([simulate(scenario, seed_stream(seed, 0)) for seed in range(30)])
    return scenario, m, collect(m, scenario)


def test_cluster_size_pmf(simulated):
    scenario, _, data = simulated
    for kind in ("SM", "MR", "VR", "BS"):
        sizes = data[kind]["sizes"]
        if sizes.size == 0:
            continue
        row = scenario.likelihood[kind]
        if not row.multipath:
            assert np.all(sizes == 1)
            continue
        top = row.min_paths + 12
        observed = np.array([np.sum(sizes == n) for n in range(row.min_paths, top)] + [np.sum(sizes >= top)])
        pmf = np.exp(row.log_size(np.arange(row.min_paths, top)))
        expected = np.append(pmf, 1 - pmf.sum()) * sizes.size
        assert np.all(sizes >= row.min_paths)
        assert stats.chisquare(observed, expected).pvalue > 1e-3, kind
        se = np.sqrt((1 - row.geometric_p) / row.geometric_p**2 / sizes.size)
        assert abs(sizes.mean() - row.mean_size) < 4 * se


def test_first_path_residual_mean_and_covariance(simulated):
    scenario, _, data = simulated
    present = {"BS"} | {kind for kind, _ in scenario.landmarks()}
    for kind in sorted(present):
        res = data[kind]["residuals"]
        row = scenario.likelihood[kind]
        n = len(res)
        assert n > 200
        np.testing.assert_array_less(np.abs(res.mean(axis=0) - row.bias), 4.5 * row.std / np.sqrt(n))
        np.testing.assert_allclose(res.std(axis=0, ddof=1) / row.std, 1.0, atol=4.5 / np.sqrt(2 * n))
        corr = np.corrcoef(res.T)
        assert np.max(np.abs(corr - np.eye(5))) < 4.5 / np.sqrt(n)


def test_diffuse_distance_distribution(simulated):
    scenario, _, data = simulated
    for kind in {"MR", "VR"} & {kind for kind, _ in scenario.landmarks()}:
        d = data[kind]["d"]
        assert d.size > 500
        row = TABLE_I[kind]
        assert abs(d.mean() - 0.435) < 4.5 * 0.3 / np.sqrt(d.size)
        assert abs(d.std(ddof=1) / 0.3 - 1) < 4.5 / np.sqrt(2 * d.size)
        assert stats.kstest(d, stats.norm(row.diffuse_mean, row.diffuse_std).cdf).pvalue > 1e-3


def test_clutter_count_is_poisson(simulated):
    scenario, m, _ = simulated
    counts = np.array([sum(c.source == "clutter" for c in s.clusters) for s in m.steps])
    lam = scenario.sensor.clutter.rate
    assert abs(counts.mean() - lam) < 4.5 * np.sqrt(lam / counts.size)
    observed = np.array([np.sum(counts == n) for n in range(5)] + [np.sum(counts >= 5)])
    pmf = stats.poisson(lam).pmf(np.arange(5))
    assert stats.chisquare(observed, np.append(pmf, 1 - pmf.sum()) * counts.size).pvalue > 1e-3
    clutter = np.vstack([c.paths for s in m.steps for c in s.clusters if c.source == "clutter"])
    lo, hi = scenario.sensor.clutter.toa_range
    assert stats.kstest(clutter[:, 0], stats.uniform(lo, hi - lo).cdf).pvalue > 1e-3


def test_detection_probability_and_visibility(simulated):
    scenario, m, _ = simulated
    p_d = scenario.sensor.detection_probability
    for j, (kind, x) in enumerate(scenario.landmarks()):
        label = f"{kind}:{j}"
        if kind == "SP":
            visible = scatterer_visible(x, m.states[:, :3], scenario.sensor.visibility_radius)
        else:
            visible = signed_distance(m.states[:, :3], x, scenario.bs) < 0
        detected = np.array([any(c.source == label for c in s.clusters) for s in m.steps])
        assert not np.any(detected & ~visible), "a vehicle behind a wall gets no cluster from it"
        n = visible.sum()
        if n > 100:
            assert abs(detected[visible].mean() - p_d) < 4.5 * np.sqrt(p_d * (1 - p_d) / n)


def test_first_path_keeps_the_shortest_delay(simulated):
    """Path 0 after sorting is the specular first path (its residual is noise-sized): no diffuse
    path was left with a shorter delay than the first path."""
    scenario, m, _ = simulated
    for step, state in zip(m.steps, m.states, strict=True):
        for c in step.clusters:
            kind, j = parse_source(c.source)
            if kind in ("clutter", "BS") or c.size == 1:
                continue
            x = m.landmarks[j][1]
            h = (
                reference_scatter(x, state, scenario.bs)
                if kind == "SP"
                else reference_surface(x, state, scenario.bs)
            )
            row = scenario.likelihood[kind]
            z = wrap_channel(c.paths[0] - h - row.bias) / row.std
            assert np.all(np.abs(z) < 7), (step.k, c.source, z)


def test_vehicle_behind_a_wall_gets_no_cluster():
    """A straight drive that crosses the plane of a wall: no cluster once behind it."""
    scenario = read_scenario(SCENARIOS["straight"])
    crossing = replace(scenario.surfaces[2], virtual_anchor=(2 * 20.0 - 0.0, 30.0, 20.0))  # wall x = 20
    scenario = replace(
        scenario, surfaces=(crossing,), sensor=replace(scenario.sensor, detection_probability=1.0)
    )
    m = simulate(scenario, seed_stream(3, 0))
    x = m.truth.trajectory[:, 0]
    detected = np.array([any(c.source == "VR:0" for c in s.clusters) for s in m.steps])
    assert np.all(detected == (x < 20.0)) and detected.any() and not detected.all()


def test_los_blocked_steps_have_no_bs_cluster():
    scenario = read_scenario(SCENARIOS["paper"])
    scenario = replace(
        scenario, sensor=replace(scenario.sensor, detection_probability=1.0, los_blocked=((3, 5),))
    )
    m = simulate(scenario, seed_stream(0, 0))
    has_bs = [any(c.source == "BS" for c in s.clusters) for s in m.steps]
    assert has_bs[:2] == [True, True] and has_bs[2:5] == [False] * 3 and all(has_bs[5:])


def test_truth_process_noise_moves_the_true_trajectory():
    scenario = read_scenario(SCENARIOS["paper"])
    noisy = replace(scenario, vehicle=replace(scenario.vehicle, truth_process_noise=True))
    clean_traj = simulate(scenario, seed_stream(0, 0)).truth.trajectory
    noisy_traj = simulate(noisy, seed_stream(0, 0)).truth.trajectory
    np.testing.assert_array_equal(noisy_traj[0], clean_traj[0])
    step = np.linalg.norm(noisy_traj[1:, :2] - clean_traj[1:, :2], axis=1)
    assert np.all(step > 0) and np.median(step[:3]) < 1.0


def test_seed_reproduces_and_streams_differ():
    scenario = read_scenario(SCENARIOS["paper"])
    a = simulate(scenario, seed_stream(5, 0))
    b = simulate(scenario, seed_stream(5, 0))
    c = simulate(scenario, seed_stream(6, 0))
    flat = [np.vstack([cl.paths for s in m.steps for cl in s.clusters]) for m in (a, b, c)]
    np.testing.assert_array_equal(flat[0], flat[1])
    assert flat[0].shape != flat[2].shape or not np.array_equal(flat[0], flat[2])
    assert seed_stream(5, 0).random() != seed_stream(5, 1).random()
    with pytest.raises(ValueError):
        seed_stream(-1, 0)


def test_streams_are_the_spawned_children():
    child = np.random.SeedSequence(11).spawn(4)[2]
    assert np.random.default_rng(child).random() == seed_stream(11, 2).random()


def test_diffuse_redraws_terminate_and_keep_the_distance(rng):
    """A first path 30 m late forces many redraws and widenings; d̂ stays the drawn distance."""
    scenario = read_scenario(SCENARIOS["paper"])
    state = np.asarray(scenario.vehicle.initial_state)
    va = np.array([0.0, 200.0, 40.0])
    tau0 = reference_surface(va, state, scenario.bs)[0] + 30.0
    params = SimulatorParams()
    paths = diffuse_paths(va, state, scenario.bs, tau0, 50, TABLE_I["VR"], params.diffuse_spread["VR"], rng)
    assert np.all(paths[:, 0] > tau0)
    d = np.array([reference_diffuse_distance(z, state, va, scenario.bs) for z in paths])
    assert abs(d.mean() - 0.435) < 0.2 and abs(d.std() - 0.3) < 0.12


PAPER = read_scenario(SCENARIOS["paper"])


def test_a_trajectory_that_overflows_is_refused_not_simulated(tmp_path):
    """Issue 16, item 4: speed or process noise of 1e300 with truth_process_noise made the
    redraw loop spin forever on NaN delays; now the trajectory is refused, naming the step."""
    from slam5g.cli import main
    from slam5g.model.fields import FormatError
    from slam5g.model.simulate import true_trajectory

    fast = replace(
        PAPER, vehicle=replace(PAPER.vehicle, initial_state=(70.7285, 0.0, 0.0, 1.57, 1e300, 0.31, 300.0))
    )
    with pytest.raises(
        FormatError, match=r"vehicle: found a true state .* at step 2, expected finite states"
    ):
        true_trajectory(fast, seed_stream(0, 0))
    noisy = replace(
        PAPER,
        vehicle=replace(PAPER.vehicle, truth_process_noise=True, process_noise_std=(1e300, 1e300, 1e-3, 0.2)),
    )
    with pytest.raises(FormatError, match="at step 2"):
        simulate(noisy, seed_stream(0, 0))
    text = SCENARIOS["paper"].read_text()
    bad = tmp_path / "s.toml"
    bad.write_text(text.replace("22.22, 0.3141592653589793", "1e300, 0.3141592653589793"))
    assert main(["simulate", str(bad), "--out", str(tmp_path / "m.json")]) == 1


def test_the_diffuse_redraw_loop_is_bounded():
    """A diffuse path that no redraw can place behind the first path (a state whose delays are
    NaN), or a NaN first path, ends in a clear error after a bounded number of redraws, not a
    hang."""
    from slam5g.model.simulate import MAX_REDRAWS

    row, va = TABLE_I["VR"], np.array([-200.0, 0.0, 40.0])
    state, bs = np.asarray(PAPER.vehicle.initial_state), PAPER.bs
    lost = state.copy()
    lost[0] = np.nan  # a position no delay can be computed from
    with pytest.raises(ValueError, match=f"in {MAX_REDRAWS} redraws"):
        diffuse_paths(va, lost, bs, 100.0, 3, row, 5.0, np.random.default_rng(0))
    with pytest.raises(ValueError, match="TOA is nan"):
        diffuse_paths(va, state, bs, float("nan"), 3, row, 5.0, np.random.default_rng(0))


def test_a_bs_row_of_several_paths_draws_its_laws():
    """With the BS row of docs/likelihood.md §A BS cluster of several paths (|Z| − 1 ~ Geo(0.6),
    excess delays Exp(2 m)), the table generator's LOS clusters follow both laws (30 seeds of the
    paper scenario: Pearson's χ² on the sizes, KS on the excess delays)."""
    from dataclasses import replace

    from slam5g.model.likelihood import TypeLikelihood

    scenario = read_scenario(SCENARIOS["paper"])
    row = TypeLikelihood(1, 0.6, (0.0,) * 5, TABLE_I["BS"].first_path_std, excess_delay_mean=2.0)
    scenario = replace(scenario, likelihood=scenario.likelihood.with_rows({"BS": row}))
    sizes, excess = [], []
    for seed in range(30):
        m = simulate(scenario, seed_stream(seed, 0))
        for c in (c for s in m.steps for c in s.clusters if c.source == "BS"):
            sizes.append(c.size)
            excess += (c.paths[1:, 0] - c.paths[0, 0]).tolist()
    sizes = np.asarray(sizes)
    observed = np.array([np.sum(sizes == 1), np.sum(sizes == 2), np.sum(sizes == 3), np.sum(sizes >= 4)])
    pmf = np.array([0.6, 0.6 * 0.4, 0.6 * 0.16, 0.4**3])
    assert stats.chisquare(observed, pmf * len(sizes)).pvalue > 0.001
    assert stats.kstest(excess, stats.expon(scale=2.0).cdf).pvalue > 0.001
