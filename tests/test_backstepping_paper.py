"""Verification of the published backstepping law (``jaxcool.controllers._backstepping_paper``).

The main check does not trust the OCR of Appendix A. V-dot is derived here by automatic
differentiation from the Lyapunov function (B.1) along the plant in error coordinates (12)-(14),
with each case's commutation (18). The implemented law must then cancel every product of
tracking errors that has a measurable coefficient, leaving exactly
-K_e eta_e^2 - K_r eta_r^2 - K_p eta_p^2 - K_f eta_f^2. Corrupting any single B1..B49 must
break that.

How the polynomial is formed (docs/backstepping-paper.md §6.1, §6.2, §8). The signals (T_e, T_r, T_inf, T_ed) are
coefficients and the errors eta are independent variables. The unknowns (Q_in, Q_o, N_p, N_f,
T_ed-dot) are zero, or are kept apart in the tests that say so. We take the part of V-dot of
degree >= 2 in eta: V-dot(eta) minus its jvp at eta = 0. The expansion convention is the
paper's own. (B.5) differentiates (T_ed - T_e)/(T_e - T_r), and writes the factor of T_r-dot as
the error eta_e and the factor of T_e-dot as the signal (T_r - T_ed); ``test_b5_b4_expansions``
checks that the derivation below reproduces (B.5) and (B.4) exactly.
"""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxcool import Command, Measurement, Reference, _params, constant_loads
from jaxcool._pytree import replace
from jaxcool.controllers import _backstepping_paper as bp

SET = bp.BacksteppingPaper()
NB = len(bp.B_NAMES)
CASES = (1, 2, 3, 4)
UNKNOWNS = ("Q_in", "Q_o", "N_p", "N_f", "T_ed_dot")
IE, IR, IP, IF = range(4)  # positions of eta_e, eta_r, eta_p, eta_f


@pytest.fixture(scope="module", autouse=True)
def x64():
    with jax.enable_x64(True):
        yield


# ---------------------------------------------------------------------------------------------
# The independent derivation.


def flow(case, P, K, eta, sig, unk, b_mult, b_add, design=True, paper_form=1.0):
    """Time derivatives along (12)-(14) for one case, as functions of the errors ``eta``.

    ``sig`` = (T_e, T_r, T_inf, T_ed) at the sample and ``unk`` = (Q_in, Q_o, N_p, N_f,
    T_ed-dot). The law under test is Table 1 (``bp.case_laws``), fed with ``bp.b_terms`` times
    ``b_mult`` plus ``b_add`` (a corruption). ``design=True`` feeds the designed u_r into the
    radiator equation (13), which is what the proof assumes; ``design=False`` feeds the u_r the
    commutation realizes, M1 Delta omega_bar_pd - M2 Delta_inf omega_fd. ``paper_form`` = 1
    expands omega_bar_pd-dot in the paper's form (see below), 0 in pure error form.
    """
    M = P.M1 * P.omega_po
    Jp, Jf = P.pump.J / P.pump.x_m, P.fan.J / P.fan.x_m
    hot, fan_on = case in (1, 3), case in (3, 4)
    Te0, Tr0, Ti0, Ted0 = sig
    Qin, Qo, Np, Nf, Ted_dot = unk
    e, r, p, f = eta

    def B_of(s):
        Te, Tr, Ti, Ted = s
        B = bp.b_terms(bp.LawSignals(Te, Tr, Ti, Ted, Te - Tr, Te - Ti), P, K, SET.T_vro)
        return {k: B[k] * b_mult[i] + b_add[i] for i, k in enumerate(bp.B_NAMES)}

    def laws(s, ee, rr):  # (u_r, u_p, u_f) of Table 1 for this case
        return bp.case_laws(B_of(s), ee, rr, p, f)[case]

    def T_vr_bar(ee):  # (18): max(u_e, 0)/M in this case
        return K.K_e * ee / M if hot else 0.0 * ee

    def w_pd_bar(s, ee):  # (18): max(-u_e, 0)/(M1 Delta) in this case
        if hot:
            return 0.0 * ee
        Te, Tr, _, Ted = s
        # Value -K_e eta_e/(M1 Delta). Its time derivative is the one in (B.5):
        # [T_ed-dot Delta + (T_r - T_ed) T_e-dot + eta_e T_r-dot]/Delta^2. The first term
        # differentiates the signal form. The second is zero at the sample; its T_r-partial
        # turns the factor (T_ed - T_e) of T_r-dot into the error eta_e. The pure error form
        # differentiates eta_e/Delta with eta_e-dot instead.
        paper = (Ted - Te) / (Te - Tr) + (e - (Ted0 - Te0)) / (Te0 - Tr)
        return -K.K_e / P.M1 * (paper_form * paper + (1.0 - paper_form) * ee / (Te - Tr))

    def w_fd(s, ee, rr):  # (18): max(F, 0)/(M2 Delta_inf) in this case
        if not fan_on:
            return 0.0 * ee
        Te, Tr, Ti, _ = s
        return (P.M1 * (Te - Tr) * w_pd_bar(s, ee) - laws(s, ee, rr)[0]) / (P.M2 * (Te - Ti))

    u_r, u_p, u_f = laws(sig, e, r)
    D, Di = Te0 - Tr0, Te0 - Ti0
    wpb, wfd = w_pd_bar(sig, e), w_fd(sig, e, r)
    u_r_plant = u_r if design else P.M1 * D * wpb - P.M2 * Di * wfd
    # (12) and (13), with T_vr = T_vro + T_bar_vr and omega_pd = omega_po + omega_bar_pd.
    Te_dot = (Qin - P.M1 * (wpb - p) * D - M * (Te0 - SET.T_vro - T_vr_bar(e)) + M * r) / P.C_e
    Tr_dot = (-Qo + M * D + u_r_plant - P.M1 * D * p + P.M2 * Di * f) / P.C_r
    s_dot = jnp.stack([Te_dot, Tr_dot, 0.0 * Te_dot, Ted_dot + 0.0 * Te_dot])
    e_dot = Ted_dot - Te_dot  # from the definitions (11)
    Tvr_dot = jax.jvp(T_vr_bar, (e,), (e_dot,))[1]
    r_dot = Tr_dot - Tvr_dot
    wpd_dot = jax.jvp(w_pd_bar, (sig, e), (s_dot, e_dot))[1]
    wfd_dot = jax.jvp(w_fd, (sig, e, r), (s_dot, e_dot, r_dot))[1]
    # (14): (J/x_m) omega-dot = f - u = -N - u.
    eta_dot = jnp.stack([e_dot, r_dot, wpd_dot + (Np + u_p) / Jp, wfd_dot + (Nf + u_f) / Jf])

    def V(z):  # (B.1)
        return 0.5 * (P.C_e * z[0] ** 2 + P.C_r * z[1] ** 2 + Jp * z[2] ** 2 + Jf * z[3] ** 2)

    vdot = jax.jvp(V, (eta,), (eta_dot,))[1]
    F = P.M1 * D * wpb - u_r
    return dict(vdot=vdot, u_r=u_r, u_p=u_p, u_f=u_f, F=F, Tvr_dot=Tvr_dot, wpd_dot=wpd_dot)


def residual(case, P, K, eta, sig, unk, b_mult, b_add, design=True, paper_form=1.0):
    """(degree >= 2 part of V-dot) + damping, and a magnitude scale to compare it with."""

    def vdot(z):
        return flow(case, P, K, z, sig, unk, b_mult, b_add, design, paper_form)["vdot"]

    lin = jax.jvp(vdot, (jnp.zeros_like(eta),), (eta,))[1]
    damp = K.K_e * eta[0] ** 2 + K.K_r * eta[1] ** 2 + K.K_p * eta[2] ** 2 + K.K_f * eta[3] ** 2
    v = vdot(eta)
    return v - lin + damp, jnp.abs(v) + jnp.abs(lin) + damp


# Row 0: the law as implemented; row 1 + i: B_{i+1} flipped in sign.
FLIPS = jnp.concatenate([jnp.ones((1, NB)), 1.0 - 2.0 * jnp.eye(NB)])


@functools.partial(jax.jit, static_argnames=("case",))
def analyse(P, K, etas, sigs, unks, b_add, paper_form, *, case):
    """Everything the tests need for one case, in one compiled function.

    ``etas`` (S, E, 4) errors at the states ``sigs`` (S, 4) with unknowns ``unks`` (S, 5);
    ``b_add`` (1 + NB, S, NB) is added to the B's of each corruption row of ``FLIPS``.
    Returns the signed residuals and their scales (1 + NB, S, E) and, for the law as
    implemented, a dict of (S, E): the flow pieces (designed u_r) and ``vdot_real`` (realized).
    """
    ones, zeros = jnp.ones(NB), jnp.zeros(NB)

    def res(eta, sig, unk, m, a):
        return residual(case, P, K, eta, sig, unk, m, a, True, paper_form)

    def pieces(eta, sig, unk):
        out = flow(case, P, K, eta, sig, unk, ones, zeros, True, paper_form)
        out["vdot_real"] = flow(case, P, K, eta, sig, unk, ones, zeros, False, paper_form)["vdot"]
        return out

    g = jax.vmap(res, (0, None, None, None, None))
    g = jax.vmap(g, (0, 0, 0, None, 0))
    g = jax.vmap(g, (None, None, None, 0, 0))
    h = jax.vmap(jax.vmap(pieces, (0, None, None)), (0, 0, 0))
    return g(etas, sigs, unks, FLIPS, b_add), h(etas, sigs, unks)


def run(P, K, etas, sigs, case, unks=None, b_add=None, paper_form=1.0):
    """``analyse`` with numpy results: relative residuals (1 + NB, S, E) and the pieces, with
    the signed residual of the law as ``res``; zero unknowns, no added corruption by default."""
    S = sigs.shape[0]
    unks = jnp.zeros((S, 5)) if unks is None else jnp.asarray(unks)
    b_add = jnp.zeros((1 + NB, S, NB)) if b_add is None else jnp.asarray(b_add)
    pf = jnp.asarray(paper_form)
    (res, scale), pieces = analyse(P, K, etas, sigs, unks, b_add, pf, case=case)
    pieces = {k: np.asarray(v) for k, v in pieces.items()}
    pieces["res"] = np.asarray(res[0])
    return np.abs(np.asarray(res)) / np.asarray(scale), pieces


# ---------------------------------------------------------------------------------------------
# Parameter sets and states consistent with each case.


def f64(tree):
    return _params.cast(tree, jnp.float64)


def normalized_params(seed: int = 7):
    """Random O(1) constants. Every B term is then of comparable size, so a corrupted term is
    not hidden under a large one; the algebra does not care about physical scale."""
    rng = np.random.default_rng(seed)
    u = lambda lo, hi: float(rng.uniform(lo, hi))  # noqa: E731
    p = _params.bench()
    P = replace(
        p, C_e=u(1, 3), C_r=u(1, 3), M1=u(0.3, 1), M2=u(0.3, 1), omega_po=u(1, 3),
        pump=replace(p.pump, J=u(0.5, 2), x_m=1.0), fan=replace(p.fan, J=u(0.5, 2), x_m=1.0),
    )  # fmt: skip
    K = bp.BacksteppingGains(u(0.5, 3), u(0.5, 3), u(0.5, 3), u(0.5, 3))
    return f64(P), f64(K)


PARAM_SETS = {
    "normalized": normalized_params,
    "bench": lambda: (f64(_params.bench()), f64(bp.BacksteppingGains())),
}

law64 = jax.jit(jax.vmap(bp.backstepping_paper_law, (0, 0, None, None, None)), static_argnums=4)


def make_states(P, n: int, seed: int):
    """Random measurements in the guard-free region (Delta >= 1 K, Delta_inf >= 5 K)."""
    rng = np.random.default_rng(seed)
    T_e = rng.uniform(316.0, 326.0, n)
    T_r = T_e - rng.uniform(1.0, 5.0, n)
    T_inf = T_e - rng.uniform(5.0, 25.0, n)
    T_ed = T_e + rng.uniform(-2.0, 2.0, n)
    omega_p = float(P.omega_po) + rng.uniform(-1.0, 10.0, n)
    omega_f = rng.uniform(0.0, 20.0, n)
    meas = Measurement(
        T_e=T_e, T_r=T_r, T_inf=T_inf, omega_p=omega_p, omega_f=omega_f,
        P_Lp=np.full(n, float(P.pump.P_L_paper)), P_Lf=np.full(n, float(P.fan.P_L_paper)),
    )  # fmt: skip
    return jax.tree_util.tree_map(jnp.asarray, meas), Reference(T_ed=jnp.asarray(T_ed))


@pytest.fixture(scope="module")
def case_states(x64):
    """{set: {case: (sigs, meas, ref, law outputs)}}: 6 states per case, chosen by the full law."""
    out = {}
    for name, make in PARAM_SETS.items():
        P, K = make()
        meas, ref = make_states(P, 600, seed=11)
        law = law64(meas, ref, P, K, SET)
        cases = np.asarray(law.case)
        out[name] = {}
        for c in CASES:
            idx = np.flatnonzero(cases == c)[:6]
            assert idx.size == 6, f"too few random states in case {c} for set {name}"
            pick = lambda t: jax.tree_util.tree_map(lambda x: x[idx], t)  # noqa: E731
            m, rf, lw = pick(meas), pick(ref), pick(law)
            sigs = jnp.stack([m.T_e, m.T_r, m.T_inf, rf.T_ed], axis=1)
            out[name][c] = (sigs, m, rf, lw)
    return out


def error_samples(sigs_and_law, seed: int, E: int = 4):
    """Random eta's, plus the law's own eta at the state as the first sample."""
    sigs, _, _, law = sigs_and_law
    S = sigs.shape[0]
    rng = np.random.default_rng(seed)
    etas = rng.normal(size=(S, E, 4)) * np.array([1.0, 2.0, 3.0, 3.0])
    own = np.stack([np.asarray(getattr(law, k)) for k in ("eta_e", "eta_r", "eta_p", "eta_f")], axis=1)
    etas[:, 0] = own
    return jnp.asarray(etas)


# ---------------------------------------------------------------------------------------------
# 1. The Lyapunov identity, and that it detects every corrupted B.


@pytest.mark.parametrize("pset", list(PARAM_SETS))
@pytest.mark.parametrize("case", CASES)
def test_lyapunov_identity(case_states, pset, case):
    P, K = PARAM_SETS[pset]()
    sc = case_states[pset][case]
    rel, _ = run(P, K, error_samples(sc, seed=case), sc[0], case)
    assert rel[0].max() < 1e-10, rel[0].max()


@pytest.fixture(scope="module")
def corruption_results(case_states):
    """Relative residual per (case, B flipped in sign) on the normalized set, max over samples."""
    P, K = PARAM_SETS["normalized"]()
    res = {}
    for c in CASES:
        sc = case_states["normalized"][c]
        rel, _ = run(P, K, error_samples(sc, seed=10 + c), sc[0], c)
        assert rel[0].max() < 1e-10
        res[c] = rel[1:].reshape(NB, -1).max(axis=1)
    return res


@pytest.mark.parametrize("name", bp.B_NAMES)
def test_sign_flipped_b_is_detected(corruption_results, name):
    i = bp.B_NAMES.index(name)
    own = bp.B_CASE[name]
    assert corruption_results[own][i] > 1e-5, f"{name} flipped is not detected in case {own}"
    for c in CASES:  # and it only matters in the case of Table 1 that uses it
        if c != own:
            assert corruption_results[c][i] < 1e-10


def _ocr_variants(sig, P, K):
    """Literal or mistaken readings of Appendix A, as replacements {B: value}."""
    Te, Tr, Ti, Ted = sig
    Ke, Kr, Ce, Cr, M1 = K.K_e, K.K_r, P.C_e, P.C_r, P.M1
    M, D, Di = M1 * P.omega_po, Te - Tr, Te - Ti
    Pj, Fj = P.pump.J / P.pump.x_m, P.fan.J / P.fan.x_m
    return {
        # B12 as printed: a copy of B13 with C_r; the derivation gives B21's form.
        "B12 printed": ("B12", M1 * D + Pj * Ke * M * (Tr - Ted) / (M1 * Cr * D**2)),
        # B21, second rendering, with K_e instead of K_e^2.
        "B21 without K_e^2": (
            "B21", M1 * D + Pj * Ke * M / (M1 * Cr * D) + Pj * Ke * (Tr - Ted) / (M1 * Ce * D**2),
        ),
        "B1 with C_e, C_r swapped": ("B1", M - Ke**2 * Ce / (M * Cr)),
        "B36 with C_e, C_r swapped": (
            "B36", Fj / (P.M2 * Di**2) * (-(M**2) / Ce + 2 * Ke**2 * Ce / Cr**2 + Ke * Kr / Ce),
        ),
        "B46 without the B31 part": (
            "B46", Fj / (P.M2 * Di**2) * M1 * (Ke * (Tr - Ti) / Ce - M * D / Ce),
        ),
        # The "eta-form" B14 (docs/backstepping-paper.md §6.2): valid under another expansion, not the paper's.
        "B14 eta-form": (
            "B14", Pj * Ke * (Tr - Ted) / (Ce * D) - K.K_p - Pj * Ke * (Te - Ted) / (Ce * D),
        ),
    }  # fmt: skip


@pytest.mark.parametrize(
    "variant",
    ["B12 printed", "B21 without K_e^2", "B1 with C_e, C_r swapped", "B36 with C_e, C_r swapped",
     "B46 without the B31 part", "B14 eta-form"],
)  # fmt: skip
def test_misread_b_is_detected(case_states, variant):
    P, K = PARAM_SETS["normalized"]()
    name = _ocr_variants(case_states["normalized"][1][0][0], P, K)[variant][0]
    case = bp.B_CASE[name]
    sc = case_states["normalized"][case]
    sigs = sc[0]
    i = bp.B_NAMES.index(name)
    add = np.zeros((1 + NB, sigs.shape[0], NB))
    for s in range(sigs.shape[0]):
        sl = bp.LawSignals(*sigs[s], sigs[s][0] - sigs[s][1], sigs[s][0] - sigs[s][2])
        B = bp.b_terms(sl, P, K, SET.T_vro)
        add[0, s, i] = _ocr_variants(sigs[s], P, K)[variant][1] - B[name]
    rel, _ = run(P, K, error_samples(sc, seed=3), sigs, case, b_add=add)
    assert rel[0].max() > 1e-5


def test_expansion_convention_matters_only_off_the_state(case_states):
    """In the pure error form of omega_bar_pd-dot, the paper's B's do not cancel (cases II, IV).
    Both forms give the same V-dot at the actual state, where eta_e = T_ed - T_e."""
    P, K = PARAM_SETS["normalized"]()
    for case in (2, 4):
        sc = case_states["normalized"][case]
        etas = error_samples(sc, seed=5)
        rel, eta_form = run(P, K, etas, sc[0], case, paper_form=0.0)
        assert rel[0].max() > 1e-5
        _, paper = run(P, K, etas, sc[0], case)
        # Sample 0 of each state is the law's own error, where eta_e = T_ed - T_e holds.
        np.testing.assert_allclose(eta_form["vdot"][:, 0], paper["vdot"][:, 0], rtol=1e-10)
        assert np.max(np.abs(eta_form["vdot"][:, 1:] - paper["vdot"][:, 1:])) > 1e-6


# ---------------------------------------------------------------------------------------------
# 2. The paper's own expansions (B.4), (B.5), the (B.3) sign, the realization gaps, the N terms.


def test_b5_b4_expansions(case_states):
    """(B.5) equals +(J_p/x_mp) omega_pd-dot eta_p, so (B.3)'s [sgn(u_e) - 1]/2 has the wrong sign;
    (B.4) equals C_r T_vr-dot eta_r. Checked with the unknowns nonzero (the full polynomials)."""
    P, K = PARAM_SETS["normalized"]()
    rng = np.random.default_rng(2)
    unk = rng.normal(size=5)
    Qin, Qo, _, _, Tdd = unk
    Ke, Ce, Cr, M1, M2 = K.K_e, P.C_e, P.C_r, P.M1, P.M2
    M, Pj = M1 * P.omega_po, P.pump.J / P.pump.x_m
    for case in CASES:
        sc = case_states["normalized"][case]
        sigs, etas = sc[0], error_samples(sc, seed=6)
        _, fl = run(P, K, etas, sigs, case, unks=np.tile(unk, (sigs.shape[0], 1)))
        deriv, u_r = fl["Tvr_dot" if case in (1, 3) else "wpd_dot"], fl["u_r"]
        Te, Tr, Ti, Ted = (np.asarray(sigs[:, k])[:, None] for k in range(4))
        e, r, p, f = (np.asarray(etas[..., k]) for k in range(4))
        D, Di, a = Te - Tr, Te - Ti, Tr - Ted
        if case in (1, 3):  # (B.4)
            F_r = (
                Cr * Ke / M * (Tdd + (M * (Te - SET.T_vro) - Qin) / Ce) * r
                - Cr * Ke**2 / (M * Ce) * e * r - Cr * Ke * M1 * D / (M * Ce) * r * p
                - Cr * Ke / Ce * r**2
            )  # fmt: skip
            np.testing.assert_allclose(Cr * deriv * r, F_r, rtol=1e-10, atol=1e-10)
            continue
        F_p = (  # (B.5) as printed
            -Pj * Ke / (M1 * D**2)
            * (Tdd * D + a * Qin / Ce - M * (Te - SET.T_vro) * a / Ce - Qo / Cr * e) * p
            - Pj * Ke / M1 * (Ke * a / (Ce * D**2) + M / (Cr * D)) * e * p
            - Pj * Ke * M * a / (M1 * Ce * D**2) * r * p
            - Pj * Ke * a / (Ce * D) * p**2
            - Pj * Ke * M2 * Di / (M1 * Cr * D**2) * e * p * f
            + Pj * Ke / (Cr * D) * e * p**2
            - Pj * Ke / (M1 * Cr * D**2) * u_r * e * p
        )  # fmt: skip
        lhs = Pj * deriv * p
        np.testing.assert_allclose(lhs, F_p, rtol=1e-10, atol=1e-10)
        assert np.max(np.abs(lhs + F_p)) > 1e-3 * np.max(np.abs(F_p))  # not -F_p as (B.3) says


@pytest.mark.parametrize("case", CASES)
def test_realization_gap_in_vdot(case_states, case):
    """With the u_r the fan-off commutation realizes, V-dot differs from the proof's by
    eta_r F (case I) and eta_r F - J_p K_e F eta_e eta_p/(M1 C_r x_mp Delta^2) (case II);
    by nothing in cases III, IV (docs/backstepping-paper.md §3.2)."""
    P, K = PARAM_SETS["normalized"]()
    sc = case_states["normalized"][case]
    sigs, etas = sc[0], error_samples(sc, seed=8)
    _, fl = run(P, K, etas, sigs, case)
    v_design, v_real, F = fl["vdot"], fl["vdot_real"], fl["F"]
    e, r, p = (np.asarray(etas[..., k]) for k in (IE, IR, IP))
    D = np.asarray(sigs[:, 0] - sigs[:, 1])[:, None]
    Pj = P.pump.J / P.pump.x_m
    expected = {
        1: r * F,
        2: r * F - Pj * K.K_e * F * e * p / (P.M1 * P.C_r * D**2),
        3: 0.0 * F,
        4: 0.0 * F,
    }[case]
    scale = np.max(np.abs(v_design))
    np.testing.assert_allclose(v_real - v_design, expected, rtol=1e-9, atol=1e-10 * scale)
    if case in (1, 2):
        assert np.max(np.abs(expected)) > 1e-3 * scale  # the gap is real


def test_unknown_disturbances_enter_as_the_proof_bounds(case_states):
    """The unknowns reach the degree-2 part only as Q_o eta_e eta_p (II, IV) and Q_in eta_e eta_f,
    Q_in eta_r eta_f (III, IV), with the coefficients of N21 (with Q_o, not Q_in), N52, N42 and
    N62 (with C_e, not C_r); they never reach degree 3."""
    P, K = PARAM_SETS["normalized"]()
    Ke, Kr, Ce, Cr, M1, M2 = K.K_e, K.K_r, P.C_e, P.C_r, P.M1, P.M2
    M, Pj, Fj = M1 * P.omega_po, P.pump.J / P.pump.x_m, P.fan.J / P.fan.x_m
    eye = np.eye(4)
    pairs = [(i, j) for i in range(4) for j in range(i, 4)]
    # e_i + e_j for the coefficient of eta_i eta_j (polarization), then random eta and 2 eta.
    rnd = np.random.default_rng(4).normal(size=(3, 4))
    etas = np.concatenate([[eye[i] + eye[j] for i, j in pairs], eye, rnd, 2 * rnd])  # 20
    unks = np.concatenate([np.zeros((1, 5)), np.eye(5)])  # none, then each unknown alone
    for case in CASES:
        sig = case_states["normalized"][case][0][0]
        Te, Tr, Ti, Ted = (float(x) for x in sig)
        D, Di = Te - Tr, Te - Ti
        sigs = jnp.tile(sig, (6, 1))  # one row per unknown vector
        chunks = [run(P, K, jnp.tile(etas[k : k + 4], (6, 1, 1)), sigs, case, unks=unks)[1]["res"]
                  for k in range(0, 20, 4)]  # fmt: skip
        vals = np.concatenate(chunks, axis=1)  # (6, 20)
        diff = vals[1:] - vals[0]  # the part each unit unknown adds, (5, 20)
        quad = diff[:, : len(pairs)]
        single = diff[:, len(pairs) : len(pairs) + 4]
        r1, r2 = diff[:, -6:-3], diff[:, -3:]

        expected = {q: np.zeros((4, 4)) for q in UNKNOWNS}
        if case in (2, 4):
            expected["Q_o"][IE, IP] = Pj * Ke / (M1 * Cr * D**2)  # N21 (corrected), N52
        if case == 3:  # N42
            expected["Q_in"][IE, IF] = Fj * (M**2 * Ce - Ke**2 * Cr) / (M2 * M * Ce**2 * Di**2)
            expected["Q_in"][IR, IF] = -Fj * (Ke * Cr + Kr * Ce) / (M2 * Ce**2 * Di**2)
        if case == 4:  # N62, with C_e in the second term
            expected["Q_in"][IE, IF] = Fj / (M2 * Di**2) * (M / Ce - Ke * (Tr - Ti) / (Ce * D))
            expected["Q_in"][IR, IF] = -Fj * Kr / (M2 * Ce * Di**2)
        for j, q in enumerate(UNKNOWNS):
            np.testing.assert_allclose(single[j], 0.0, atol=1e-10, err_msg=f"{q} squares")
            coef = np.zeros((4, 4))
            for k, (a, b) in enumerate(pairs):
                if a != b:
                    coef[a, b] = quad[j, k] - single[j, a] - single[j, b]
            np.testing.assert_allclose(coef, expected[q], atol=1e-10, err_msg=q)
            np.testing.assert_allclose(r2[j], 4 * r1[j], rtol=1e-9, atol=1e-10, err_msg=q)
            quad_form = np.einsum("ni,ij,nj->n", rnd, coef, rnd)
            np.testing.assert_allclose(r1[j], quad_form, rtol=1e-9, atol=1e-10, err_msg=q)
        if case == 4:  # the printed N62 (C_r in the second term) is not what the derivation gives
            printed = Fj / (M2 * Di**2) * (M / Ce - Ke * (Tr - Ti) / (Cr * D))
            assert abs(printed - expected["Q_in"][IE, IF]) > 1e-3 * abs(expected["Q_in"][IE, IF])


# ---------------------------------------------------------------------------------------------
# 3. The full law: wiring, realized u_r, guards, limits, transforms, precision.


@pytest.mark.parametrize("case", CASES)
def test_full_law_matches_table1(case_states, case):
    """The law's errors, targets, case and openings, recomputed here from (11), (18), (19)."""
    P, K = PARAM_SETS["bench"]()
    _, m, rf, law = case_states["bench"][case]
    M = P.M1 * P.omega_po
    for s in range(m.T_e.shape[0]):
        Te, Tr, Ti, Ted = (float(x[s]) for x in (m.T_e, m.T_r, m.T_inf, rf.T_ed))
        e = Ted - Te
        u_e = K.K_e * e
        r = Tr - (SET.T_vro + max(u_e, 0.0) / M)
        wpb = max(-u_e, 0.0) / (P.M1 * (Te - Tr))
        B = bp.b_terms(bp.LawSignals(Te, Tr, Ti, Ted, Te - Tr, Te - Ti), P, K, SET.T_vro)
        u_r0 = bp.case_laws(B, e, r, 0.0, 0.0)[case][0]
        F = P.M1 * (Te - Tr) * wpb - u_r0
        assert (u_e > 0, F > 0) == {1: (1, 0), 2: (0, 0), 3: (1, 1), 4: (0, 1)}[case]
        w_pd = min(P.omega_po + wpb, P.omega_p_max)
        w_fd = min(max(F, 0.0) / (P.M2 * (Te - Ti)), P.omega_f_max)
        p, f = w_pd - float(m.omega_p[s]), w_fd - float(m.omega_f[s])
        u_r, u_p, u_f = bp.case_laws(B, e, r, p, f)[case]
        Mp = P.pump.B_m / P.pump.D_m * P.pump.C_d * P.pump.w
        Mp = Mp * np.sqrt((P.pump.P_S - float(m.P_Lp[s])) / P.pump.rho)
        got = {k: float(getattr(law, k)[s]) for k in ("eta_r", "eta_p", "eta_f", "u_r", "u_p", "u_f", "X_p")}
        want = dict(eta_r=r, eta_p=p, eta_f=f, u_r=u_r, u_p=u_p, u_f=u_f,
                    X_p=min(max(u_p, 0.0) / Mp, 1.0))  # fmt: skip
        for k in want:
            np.testing.assert_allclose(got[k], want[k], rtol=1e-11, atol=1e-9, err_msg=k)
        assert int(law.case[s]) == case
        # What the commutation realizes: M1 Delta omega_bar_pd - M2 Delta_inf omega_fd.
        u_r_real = P.M1 * (Te - Tr) * (float(law.omega_pd[s]) - P.omega_po)
        u_r_real -= P.M2 * (Te - Ti) * float(law.omega_fd[s])
        if case in (1, 2):  # fan off: u_r + F = M1 Delta omega_bar_pd (0 in I, -K_e eta_e in II)
            np.testing.assert_allclose(u_r_real, 0.0 if case == 1 else -u_e, atol=1e-8)
            np.testing.assert_allclose(u_r_real, float(law.u_r[s] + law.F[s]), atol=1e-7)
            assert bool(law.limits["limit_fan_off"][s]) and not bool(law.realized[s])
        elif not bool(law.limits["limit_omega_fd"][s]):
            np.testing.assert_allclose(u_r_real, float(law.u_r[s]), rtol=1e-10, atol=1e-7)


def test_law_reads_the_b_terms(case_states, monkeypatch):
    """The law evaluates ``bp.b_terms`` at call time, so the verified dict is the one used."""
    P, K = PARAM_SETS["bench"]()
    _, m, rf, law = case_states["bench"][4]
    one = jax.tree_util.tree_map(lambda x: x[0], (m, rf))
    base = bp.backstepping_paper_law(*one, P, K, SET)
    real = bp.b_terms

    def corrupted(*args):
        B = dict(real(*args))
        B["B26"] = -B["B26"]
        return B

    monkeypatch.setattr(bp, "b_terms", corrupted)
    bad = bp.backstepping_paper_law(*one, P, K, SET)
    mm = one[0]
    sig = bp.LawSignals(mm.T_e, mm.T_r, mm.T_inf, one[1].T_ed, mm.T_e - mm.T_r, mm.T_e - mm.T_inf)
    B = real(sig, P, K, SET.T_vro)
    np.testing.assert_allclose(bad.u_p - base.u_p, -2 * B["B26"] * base.eta_e ** 2)


def test_case_selection_at_the_boundaries():
    """Table 1: u_e <= 0 belongs to II/IV and F <= 0 to the fan-off cases I/II."""
    sel = lambda ue, F: int(bp.select_case(jnp.asarray(ue), jnp.asarray(F)))  # noqa: E731
    assert (sel(1.0, -1.0), sel(0.0, 0.0), sel(1.0, 1.0), sel(-1.0, 1.0)) == (1, 2, 3, 4)
    assert (sel(0.0, 1.0), sel(1.0, 0.0), sel(-1.0, 0.0)) == (4, 1, 2)


def bench_meas(**kw):
    base = dict(T_e=323.33, T_r=320.52, T_inf=300.0, omega_p=42.0, omega_f=154.0,
                P_Lp=6.9e5, P_Lf=4.5e5)  # fmt: skip
    base.update(kw)
    return Measurement(**{k: jnp.asarray(v, jnp.float64) for k, v in base.items()})


P_S_P, P_S_F = 3.45e6, 6.89e6
GUARD_CASES = {
    "delta_zero": (dict(T_r=323.33), {"guard_delta"}),
    "delta_negative": (dict(T_r=325.0), {"guard_delta"}),
    "te_eq_tinf": (dict(T_inf=323.33), {"guard_delta_inf"}),
    "pl_eq_ps": (dict(P_Lp=P_S_P, P_Lf=P_S_F), {"guard_Mp", "guard_Mf"}),
    "pl_gt_ps": (dict(P_Lp=P_S_P + 1e6, P_Lf=P_S_F + 1e6), {"guard_Mp", "guard_Mf"}),
    "all": (dict(T_r=323.33, T_inf=323.33, P_Lp=P_S_P, P_Lf=P_S_F),
            {"guard_delta", "guard_delta_inf", "guard_Mp", "guard_Mf"}),
}  # fmt: skip
FLOAT_OUT = ("u_e", "u_r", "u_p", "u_f", "F", "omega_pd", "omega_fd", "T_vr", "X_p", "X_f",
             "X_p_raw", "X_f_raw", "M_p", "M_f", "eta_e", "eta_r", "eta_p", "eta_f")  # fmt: skip


def _outputs(P, K, meas, ref):
    out = bp.backstepping_paper_law(meas, ref, P, K, SET)
    return jnp.stack([getattr(out, k) for k in FLOAT_OUT]), out


_outputs_jit = jax.jit(_outputs)
# jax.grad of a weighted sum: any NaN or inf in one output's gradient shows in the sum's.
_outputs_grad = jax.jit(
    jax.grad(lambda P, K, m, r, w: jnp.sum(w * _outputs(P, K, m, r)[0]), argnums=(1, 2, 3))
)
WEIGHTS = jnp.asarray(np.random.default_rng(0).uniform(0.5, 1.5, len(FLOAT_OUT)))


@pytest.mark.parametrize("T_ed", [321.0, 325.0, 323.33])  # u_e < 0, u_e > 0, u_e = 0
@pytest.mark.parametrize("scenario", list(GUARD_CASES))
def test_guards_keep_values_and_gradients_finite(scenario, T_ed):
    P, K = f64(_params.bench()), f64(bp.BacksteppingGains())
    kw, expected = GUARD_CASES[scenario]
    args = (P, K, bench_meas(**kw), Reference(T_ed=jnp.asarray(T_ed)))
    vals, out = _outputs_jit(*args)
    assert np.all(np.isfinite(np.asarray(vals)))
    acted = {k for k, v in out.guards.items() if bool(v)}
    assert acted == expected
    assert int(out.n_guard) == len(expected)
    leaves = jax.tree_util.tree_leaves(_outputs_grad(*args, WEIGHTS))
    assert len(leaves) == 12 and all(np.all(np.isfinite(np.asarray(x))) for x in leaves)


def test_openings_are_clipped_and_flagged():
    # The published law is designed for constant load torques (f_p = B_m w + T_L): the paper's
    # loads, not the bench's fan-law default.
    P, K = f64(constant_loads(_params.bench())), f64(bp.BacksteppingGains())
    law = lambda m, T_ed: _outputs_jit(P, K, m, Reference(T_ed=jnp.asarray(T_ed)))[1]  # noqa: E731
    # In (14) the opening decelerates the motor, so a pump far above its target asks for
    # u_p > M_p (valve nearly starved here, M_p at its floor) ...
    hi = law(bench_meas(omega_p=140.0, P_Lp=P_S_P - 1e3), 321.0)
    assert float(hi.X_p_raw) > 1.0 and float(hi.X_p) == 1.0
    assert bool(hi.limits["limit_Xp"]) and bool(hi.guards["guard_Mp"]) and not bool(hi.realized)
    # ... and a pump far below its target gives u_p < 0: the valve closes.
    lo = law(bench_meas(omega_p=0.0), 321.0)
    assert float(lo.u_p) < 0.0 and float(lo.X_p) == 0.0 and bool(lo.limits["limit_up"])
    # A huge cooling demand on a small Delta: omega_pd is clipped at omega_p,max.
    sat = law(bench_meas(T_r=322.8), 310.0)
    assert float(sat.omega_pd) == 150.0 and bool(sat.limits["limit_omega_pd"])


def test_gradients_match_finite_differences():
    """jax.grad of u_p, u_f, X_p, X_f against central differences, at a state inside (0, 1)."""
    P, K = f64(_params.bench()), f64(bp.BacksteppingGains())
    meas, ref = bench_meas(omega_p=41.97, omega_f=154.52), Reference(T_ed=jnp.asarray(322.0))
    vals, out = _outputs_jit(P, K, meas, ref)
    assert 0.0 < float(out.X_p) < 1.0 and 0.0 < float(out.X_f) < 1.0
    for name in ("u_p", "u_f", "X_p", "X_f"):
        w = jnp.zeros(len(FLOAT_OUT)).at[FLOAT_OUT.index(name)].set(1.0)
        gK, gm, _ = _outputs_grad(P, K, meas, ref, w)
        for field, h in (("K_e", 1e-3), ("K_r", 1e-3), ("K_p", 1e-3), ("K_f", 1e-3)):
            up = _outputs_jit(P, replace(K, **{field: getattr(K, field) + h}), meas, ref)[0]
            dn = _outputs_jit(P, replace(K, **{field: getattr(K, field) - h}), meas, ref)[0]
            fd = (up - dn)[FLOAT_OUT.index(name)] / (2 * h)
            np.testing.assert_allclose(getattr(gK, field), fd, rtol=1e-6, atol=1e-9)
        for field, h in (("T_e", 1e-5), ("T_r", 1e-5), ("omega_f", 1e-5), ("P_Lp", 1.0)):
            up = _outputs_jit(P, K, replace(meas, **{field: getattr(meas, field) + h}), ref)[0]
            dn = _outputs_jit(P, K, replace(meas, **{field: getattr(meas, field) - h}), ref)[0]
            fd = (up - dn)[FLOAT_OUT.index(name)] / (2 * h)
            np.testing.assert_allclose(getattr(gm, field), fd, rtol=1e-5, atol=1e-7)


def test_jit_vmap_and_loop_agree(case_states):
    P, K = PARAM_SETS["bench"]()
    _, m, rf, law = case_states["bench"][3]  # law: jit(vmap(law)) over the 600 states
    for s in range(m.T_e.shape[0]):
        _, one = _outputs_jit(P, K, *jax.tree_util.tree_map(lambda x: x[s], (m, rf)))
        for k in FLOAT_OUT:
            np.testing.assert_allclose(getattr(one, k), getattr(law, k)[s], rtol=1e-12, err_msg=k)
    eager = bp.backstepping_paper_law(*jax.tree_util.tree_map(lambda x: x[0], (m, rf)), P, K, SET)
    for k in FLOAT_OUT:
        np.testing.assert_allclose(getattr(eager, k), getattr(law, k)[0], rtol=1e-12, err_msg=k)


@pytest.mark.parametrize("dtype", [jnp.float32, jnp.float64])
def test_dtype_follows_inputs(dtype):
    P = _params.cast(_params.bench(), dtype)
    K = _params.cast(bp.BacksteppingGains(), dtype)
    meas = jax.tree_util.tree_map(lambda x: x.astype(dtype), bench_meas(omega_p=41.97))
    ref = Reference(T_ed=jnp.asarray(322.0, dtype))
    ctrl = bp.BacksteppingPaper()
    cmd, state, info = jax.jit(ctrl.__call__, static_argnums=6)(0.0, meas, ref,
                                                              jnp.zeros((), dtype), P, K, 5e-3)
    assert cmd.X_p.dtype == dtype and cmd.X_f.dtype == dtype
    assert all(v.dtype == dtype for v in jax.tree_util.tree_leaves(info))
    _, ref64 = _outputs_jit(
        f64(_params.bench()), f64(K), jax.tree_util.tree_map(lambda x: x.astype(jnp.float64), meas),
        Reference(T_ed=jnp.asarray(322.0)),
    )
    tol = 2e-3 if dtype == jnp.float32 else 1e-12
    np.testing.assert_allclose(cmd.X_p, ref64.X_p, rtol=tol, atol=tol)
    np.testing.assert_allclose(cmd.X_f, ref64.X_f, rtol=tol, atol=tol)


def test_controller_interface():
    ctrl = bp.BacksteppingPaper()
    assert ctrl.name == "backstepping-paper" and hash(ctrl) == hash(bp.BacksteppingPaper())
    g = ctrl.default_gains()
    assert (g.K_e, g.K_r, g.K_p, g.K_f) == (1500.0, 1500.0, 2000.0, 2500.0)
    P = f64(_params.bench())
    state = jnp.asarray(3.0)
    cmd, new_state, info = ctrl(0.0, bench_meas(omega_p=0.0), Reference(T_ed=321.0), state, P, g,
                                5e-3)  # fmt: skip
    assert isinstance(cmd, Command) and new_state is state
    assert 0.0 <= float(cmd.X_p) <= 1.0 and 0.0 <= float(cmd.X_f) <= 1.0
    signals = {"guard": info.guard, "limit": info.limit, **info.signals}
    for k in ("guard", "limit", "case", *bp.INFO_KEYS):
        assert k in signals and jnp.shape(signals[k]) == ()
        assert jnp.issubdtype(signals[k].dtype, jnp.floating)
    assert float(info.signals["case"]) in (1.0, 2.0, 3.0, 4.0) and float(info.limit) >= 1.0


# ---------------------------------------------------------------------------------------------
# 4. Spot checks against the documented numbers (bench set, 12 kW: docs/parameters.md §3.6,
# docs/backstepping-paper.md §6.5).


def reduced_f(motor):
    """f of eq. (14) with P_L held at the prescribed value (P_L-dot = 0) [N]."""
    P_L = motor.P_L_paper
    T_L = motor.T_L0  # constant load (T_L2 = 0 in the bench set)
    return ((motor.D_m**2 + motor.B_m * motor.C_im) * P_L / motor.D_m - T_L) / motor.x_m


def test_bench_steady_state_and_magnitudes():
    # The published law is designed for constant load torques (f_p = B_m w + T_L): the paper's
    # loads, not the bench's fan-law default.
    P, K = f64(constant_loads(_params.bench())), f64(bp.BacksteppingGains())
    Q_in, T_inf, T_ed = 12e3, 300.0, 322.0
    ref = Reference(T_ed=jnp.asarray(T_ed))
    fp, ff = reduced_f(P.pump), reduced_f(P.fan)

    def law_at(x):
        meas = Measurement(T_e=x[0], T_r=x[1], T_inf=jnp.asarray(T_inf), omega_p=x[2],
                           omega_f=x[3], P_Lp=P.pump.P_L_paper, P_Lf=P.fan.P_L_paper)  # fmt: skip
        return bp.backstepping_paper_law(meas, ref, P, K, SET)

    def rhs(x):  # the reduced plant (1), (2), (14) with Q_o = 0, scaled to O(1)
        out = law_at(x)
        q_c = P.M1 * x[2] * (x[0] - x[1])
        # u = M X where the law is realized (checked below); u is smooth, X has kinks.
        return jnp.stack([(Q_in - q_c) / 1e4, (q_c - P.M2 * x[3] * (x[0] - T_inf)) / 1e4,
                          (fp - out.u_p) / 1e2, (ff - out.u_f) / 1e2])  # fmt: skip

    x = jnp.array([323.3, 320.5, 42.0, 154.0])
    step = jax.jit(lambda x: x - jnp.linalg.solve(jax.jacfwd(rhs)(x), rhs(x)))
    for _ in range(30):
        x = step(x)
    assert np.max(np.abs(np.asarray(rhs(x)))) < 1e-9
    out = law_at(x)
    Te, Tr = float(x[0]), float(x[1])
    assert int(out.case) == 4 and bool(out.realized) and int(out.n_guard) == 0
    np.testing.assert_allclose(out.M_p * out.X_p, fp, rtol=1e-9)  # so X realizes u
    np.testing.assert_allclose(out.M_f * out.X_f, ff, rtol=1e-9)
    np.testing.assert_allclose(float(out.eta_e), -1.33, atol=0.01)
    # docs/parameters.md §3.6's 2.81 K and 42.0 rad/s are for ideal actuators (omega_p = omega_pd). On (14)
    # the pump settles where u_p = f_p, i.e. eta_p = (M1 Delta (eta_e + eta_r) - f_p)/K_p
    # (J_p terms aside) = +0.25 rad/s: 41.7 rad/s, and Delta 0.6 % larger.
    eta_p = (P.M1 * (Te - Tr) * float(out.eta_e + out.eta_r) - fp) / K.K_p
    np.testing.assert_allclose(float(out.eta_p), eta_p, rtol=1e-3)
    np.testing.assert_allclose(float(out.eta_p), 0.246, atol=0.002)
    np.testing.assert_allclose(Te - Tr, 2.81, atol=0.02)
    np.testing.assert_allclose(float(x[2]), 41.7, atol=0.05)
    np.testing.assert_allclose(float(x[3]), 154.0, atol=1.0)
    np.testing.assert_allclose(float(out.X_p), 0.113, atol=1e-3)
    np.testing.assert_allclose(float(out.M_p), 1185.0, atol=1.0)
    np.testing.assert_allclose(float(out.M_f), 156.0, atol=0.5)
    np.testing.assert_allclose(float(out.X_f), 0.50, atol=0.015)  # notes: 0.49 at 448 kPa

    # Magnitudes (docs/backstepping-paper.md §6.5) at the ideal-actuator steady state.
    Te, Tr = 322.0 + 1.33, 322.0 + 1.33 - 2.81
    sig = bp.LawSignals(Te, Tr, T_inf, T_ed, Te - Tr, Te - T_inf)
    B = bp.b_terms(sig, P, K, SET.T_vro)
    M = P.M1 * P.omega_po
    # J_p K_e M/(M1 C_r x_mp Delta) = B26 Delta
    np.testing.assert_allclose(float(B["B26"]) * (Te - Tr), 0.02, atol=0.001)
    np.testing.assert_allclose(float(B["B18"]), 286.0, atol=1.0)  # M1 Delta
    phi1 = float(B["B49"]) * P.C_e * (Te - T_inf) / (K.K_r * M)
    np.testing.assert_allclose(phi1, 0.086, atol=0.001)
    # The J_p terms are negligible in u_p (0.1 %), the J_f terms are not in u_f.
    assert abs(float(B["B21"]) / float(B["B18"]) - 1.0) < 1e-3
    assert abs(float(B["B42"]) + P.M2 * (Te - T_inf)) > 0.3 * P.M2 * (Te - T_inf)
    np.testing.assert_allclose(-float(B["B35"]) - K.K_f, 0.66, atol=0.01)
