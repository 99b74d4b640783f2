"""Static and long-horizon metrics against closed forms, scipy and direct counts."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from scipy import stats
from scipy.integrate import quad

from conftest import random_walk_model
from ombrl.data import Transitions
from ombrl.metrics import P_MIN, ks_per_dim, long_horizon_metrics, r2_per_dim, static_metrics
from ombrl.models.mixture import Mixture, mixture_cdf, mixture_logpdf


def gaussian(mu, sd) -> Mixture:
    mu, sd = np.asarray(mu, np.float64), np.asarray(sd, np.float64)
    return Mixture(np.zeros(mu.shape + (1,)), mu[..., None], sd[..., None])


@pytest.fixture
def gauss_data():
    rng = np.random.default_rng(0)
    n, d = 20000, 3
    mu = rng.normal(size=(n, d)) * [1.0, 5.0, 0.1]
    sd = rng.uniform(0.5, 2.0, size=(n, d)) * [1.0, 0.1, 0.01]
    return mu + sd * rng.normal(size=(n, d)), mu, sd


def test_perfect_model_is_calibrated(gauss_data):
    y, mu, sd = gauss_data
    m = static_metrics(y, gaussian(mu, sd))
    n = len(y)
    # Kolmogorov 99.9% bound; the i/N convention adds at most 1/N
    assert max(m["per_dim"]["KS"]) < 1.95 / np.sqrt(n) + 1.0 / n
    counts, _ = np.histogram(m["pit"], bins=10, range=(0, 1))
    assert stats.chisquare(counts).pvalue > 1e-3
    assert m["aggregate"]["OR"] == 0.0


def test_too_wide_model_has_known_ks(gauss_data):
    y, mu, sd = gauss_data
    m = static_metrics(y, gaussian(mu, 2 * sd))
    # PIT = Phi(Z / 2) with Z ~ N(0, 1): its CDF is G(u) = Phi(2 Phi^-1(u)); KS = sup |G(u) - u|
    u = np.linspace(1e-4, 1 - 1e-4, 200001)
    expected = np.max(np.abs(stats.norm.cdf(2 * stats.norm.ppf(u)) - u))
    assert np.allclose(m["per_dim"]["KS"], expected, atol=3e-2 / 2)
    # closed form: the sup is at x* with 2 phi(2x) = phi(x), i.e. x* = sqrt(2 ln 2 / 3)
    x = np.sqrt(2 * np.log(2) / 3)
    assert expected == pytest.approx(stats.norm.cdf(2 * x) - stats.norm.cdf(x), abs=1e-6)


def test_r2_by_hand():
    rng = np.random.default_rng(1)
    y, pred = rng.normal(size=(100, 2)), rng.normal(size=(100, 2))
    sse, sst = ((y - pred) ** 2).sum(0), ((y - y.mean(0)) ** 2).sum(0)
    assert np.allclose(r2_per_dim(y, pred), 1 - sse / sst)
    m = static_metrics(y, gaussian(pred, np.ones_like(pred)))
    assert m["aggregate"]["R2"] == pytest.approx(np.mean(1 - sse / sst))


def test_lr_of_the_baseline_itself_is_one():
    # no point beyond ~4 std, so no point falls under p_min and LR compares all points
    y = np.clip(np.random.default_rng(5).normal(size=(20000, 3)), -3.5, 3.5) * [1.0, 5.0, 0.1]
    base = gaussian(np.broadcast_to(y.mean(0), y.shape), np.broadcast_to(y.std(0), y.shape))
    m = static_metrics(y, base)
    assert m["aggregate"]["LR"] == pytest.approx(1.0, rel=1e-4)
    assert np.allclose(m["per_dim"]["LR"], 1.0, rtol=1e-4)
    assert m["aggregate"]["OR"] == 0.0


def test_lr_matches_direct_formula(gauss_data):
    y, mu, sd = gauss_data
    y, mu, sd = y[:500], mu[:500], sd[:500] * 0.5
    m = static_metrics(y, gaussian(mu, sd))
    logp = stats.norm.logpdf(y, mu, sd)
    valid = np.exp(logp) > P_MIN
    base = stats.norm.logpdf(y, y.mean(0), y.std(0))
    assert m["aggregate"]["LR"] == pytest.approx(np.exp(logp[valid].mean() - base.mean()), rel=1e-4)
    j = 1
    assert m["per_dim"]["LR"][j] == pytest.approx(np.exp(logp[valid[:, j], j].mean() - base[:, j].mean()),
                                                  rel=1e-4)


def test_outlier_rate_counts_and_tiny_stds():
    rng = np.random.default_rng(2)
    n, d = 1000, 2
    mu, sd = np.zeros((n, d)), np.ones((n, d))
    y = rng.normal(size=(n, d))
    y[:30, 0] = 8.0  # pdf(8) ~ 5e-15 < p_min
    sd[30:37, 1] = 1e-30  # tiny std and y != mu: density underflows, must count as an outlier, not NaN
    m = static_metrics(y, gaussian(mu, sd))
    p = stats.norm.pdf(y, mu, sd)
    direct = (p <= P_MIN)
    assert m["per_dim"]["OR"][0] == pytest.approx(direct[:, 0].mean()) and direct[:, 0].sum() >= 30
    assert m["per_dim"]["OR"][1] == pytest.approx(7 / n)
    assert m["aggregate"]["OR"] == pytest.approx(direct.sum() / (n * d))
    assert np.isfinite(m["aggregate"]["LR"]) and np.isfinite(m["pit"]).all()


def test_ks_agrees_with_scipy(gauss_data):
    y, mu, sd = gauss_data
    pit = np.asarray(mixture_cdf(gaussian(mu, 1.3 * sd), y))
    ours = ks_per_dim(pit)
    for j in range(pit.shape[1]):
        ref = stats.kstest(pit[:, j], "uniform").statistic
        assert abs(ours[j] - ref) <= 1.0 / len(pit) + 1e-12


def test_mixture_formulas_against_scipy():
    rng = np.random.default_rng(3)
    y = rng.normal(size=(50, 2))
    # D = 1 equals the Gaussian
    mu, sd = rng.normal(size=(50, 2)), rng.uniform(0.2, 2, (50, 2))
    g = gaussian(mu, sd)
    assert np.allclose(mixture_logpdf(g, y), stats.norm.logpdf(y, mu, sd), atol=1e-5)
    assert np.allclose(mixture_cdf(g, y), stats.norm.cdf(y, mu, sd), atol=1e-6)
    # D = 3 equals the weighted sum of scipy densities
    w = rng.dirichlet(np.ones(3), size=(50, 2))
    mus, sds = rng.normal(size=(50, 2, 3)), rng.uniform(0.2, 2, (50, 2, 3))
    m = Mixture(jnp.log(w), mus, sds)
    pdf = (w * stats.norm.pdf(y[..., None], mus, sds)).sum(-1)
    cdf = (w * stats.norm.cdf(y[..., None], mus, sds)).sum(-1)
    assert np.allclose(np.exp(mixture_logpdf(m, y)), pdf, rtol=1e-4)
    assert np.allclose(mixture_cdf(m, y), cdf, atol=1e-5)
    # the mixture's CDF is the integral of its density
    def f(t):
        return float((w[0, 0] * stats.norm.pdf(t, mus[0, 0], sds[0, 0])).sum())
    assert quad(f, -np.inf, y[0, 0])[0] == pytest.approx(float(cdf[0, 0]), abs=1e-6)


def test_long_horizon_of_random_walk_matches_analytic():
    model, sigma = random_walk_model(0.1, obs_dim=2, action_dim=1)
    rng = np.random.default_rng(4)
    n_ep, T = 400, 12
    s0 = rng.normal(size=(n_ep, 1, 2))
    steps = sigma * rng.normal(size=(n_ep, T, 2))
    traj = np.concatenate([s0, s0 + np.cumsum(steps, axis=1)], axis=1)  # [n_ep, T+1, 2]
    obs, nxt = traj[:, :-1].reshape(-1, 2), traj[:, 1:].reshape(-1, 2)
    ids = np.repeat(np.arange(n_ep), T)
    ends = np.r_[ids[1:] != ids[:-1], True]
    rewards = sigma * rng.normal(size=len(ids))  # the model's reward is also N(0, sigma)
    t = Transitions.from_arrays(obs, np.zeros((len(ids), 1)), rewards, nxt, np.zeros(len(ids)), ends, ids)
    lh = long_horizon_metrics(model, t, jax.random.PRNGKey(0), max_horizon=10, n_samples=200, n_starts=400)
    r2 = np.array(lh["R2_per_dim"])[:, :2]
    L = np.arange(1, 11)[:, None]
    # E[s_{t+L} | s_t] = s_t; error variance L sigma^2; s_{t+L} has variance var(s_t) + L sigma^2
    from ombrl.metrics.long_horizon import start_points

    var_s = np.var(t.obs[start_points(t, 10, 400, 0)], axis=0)  # the start states actually used
    analytic = 1 - L * sigma**2 / (var_s + L * sigma**2)
    assert np.allclose(r2, analytic, atol=0.01)
    ks = np.array(lh["KS_per_dim"])
    assert ks.max() < 0.12  # calibrated: KS of 400 starts with a 200-sample empirical CDF
