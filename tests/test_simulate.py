"""Strides: energy balance, event- vs timing-based, an independent scipy integration, bad input."""
import numpy as np
import pytest

from slipgen.errors import SimulationError
from slipgen.hybrid import pattern_for
from slipgen.orbit import apex_state, gait_pattern
from slipgen.reference import ReferenceModel, ReferenceSimulator
from slipgen.simulate import Simulator, simulate_strides

CASES = [  # model, gait, apex, parameter overrides
    ("nc_hopper", "HP", {"y": 1.4, "dx": 0.3, "dalpha": 0.5}, {"l_thrust": 0.2}),
    ("nc_biped", "RP", {"y": 1.3, "dx": 0.1}, {"l_thrust": 0.1}),
    ("nc_biped", "HP", {"y": 1.3}, {"l_thrust": 0.1}),
    ("extended_slip_hopper", "HP", {"y": 1.2, "dx": 0.2, "dalpha": 0.3}, {}),
    ("extended_slip_biped", "RP", {"y": 1.1, "dalpha_L": 0.2}, {}),
    ("slip", "run", {"y": 1.0, "dx": 5.0, "alpha": 0.383972435}, {}),
]


def _setup(compiled, name, gait, apex, over):
    cm = compiled(name)
    p = cm.params(over)
    return cm, gait_pattern(cm.model, gait), apex_state(cm.model, apex, p), p


@pytest.mark.parametrize("name,gait,apex,over", CASES)
def test_energy_balance_closes(name, gait, apex, over, compiled):
    cm, pat, x0, p = _setup(compiled, name, gait, apex, over)
    for st in simulate_strides(cm, pat, x0, p, strides=1):
        e = st.energy
        assert abs(e["balance_residual"]) < 1e-9 * abs(e["start"])
        if cm.model.conservative:
            assert abs(e["end"] - e["start"]) < 1e-9 * abs(e["start"])
            assert e["touchdown_loss"] == pytest.approx(0, abs=1e-9 * e["start"])
        else:
            assert e["touchdown_loss"] > 0 and e["dissipated"] > 0 and e["thrust_input"] > 0


@pytest.mark.parametrize("name", ["extended_slip_hopper", "slip", "extended_slip_biped"])
def test_conservative_templates_conserve_energy_along_the_stride(name, compiled):
    case = next(c for c in CASES if c[0] == name)
    cm, pat, x0, p = _setup(compiled, *case[:1], case[1], case[2], case[3])
    st = Simulator(cm, pat).stride(x0, p)
    legs = cm.model.leg_names
    E = [np.sum(cm.call("energy", x, p, pat.phases[k].flags(legs)[1]))
         for x, k in zip(st.states, st.modes)]
    assert np.ptp(E) < 1e-9 * abs(E[0])


@pytest.mark.parametrize("name,gait,apex,over", CASES)
def test_event_and_timing_based_agree(name, gait, apex, over, compiled):
    cm, pat, x0, p = _setup(compiled, name, gait, apex, over)
    sim = Simulator(cm, pat)
    st = sim.stride(x0, p)
    T = np.diff([0.0] + [e.time for e in st.events])
    tt = sim.timed(x0, p, T)
    assert np.abs(tt.end - st.end).max() < 1e-9
    assert np.abs(tt.guard_residuals).max() < 1e-9 * max(1.0, np.abs(p).max())


@pytest.mark.parametrize("name,gait,apex,over", CASES)
def test_stride_equals_independent_scipy_integration(name, gait, apex, over, compiled):
    cm, pat, x0, p = _setup(compiled, name, gait, apex, over)
    st = Simulator(cm, pat).stride(x0, p)
    ref = ReferenceSimulator(ReferenceModel(cm.model), pat, rtol=1e-12, atol=1e-12)
    xe, times = ref.stride(x0, p)
    scale = max(1.0, np.abs(xe).max())
    assert np.abs(st.end - xe).max() < 1e-9 * scale
    assert np.allclose([e.time for e in st.events], times, atol=1e-9)


def test_invalid_starts_fail_cleanly(compiled):
    cm = compiled("nc_hopper")
    pat = pattern_for(cm.model, "hop")
    p = cm.params()
    sim = Simulator(cm, pat)
    with pytest.raises(SimulationError, match="not above the ground"):
        sim.stride(apex_state(cm.model, {"y": 0.5}, p), p)
    with pytest.raises(SimulationError, match="entries"):
        sim.stride(np.zeros(3), p)
    with pytest.raises(SimulationError, match="fully compressed"):
        soft = cm.params({"k_l": 0.05})
        sim.stride(apex_state(cm.model, {"y": 3.0}, soft), soft)
    with pytest.raises(SimulationError, match="negative duration"):
        sim.timed(apex_state(cm.model, {"y": 1.5}, p), p, [1.0, -0.1, 0.5, 0.5])


def test_a_failed_stride_leaves_the_step_sizes_as_they_were(compiled):
    """A wild state shrinks the flight step 2e5-fold before it fails (dalpha = 1e4): the next
    good stride must take the steps it took before, not crawl (it once stalled a solve)."""
    cm = compiled("nc_hopper")
    pat = pattern_for(cm.model, "hop")
    p = cm.params()
    sim = Simulator(cm, pat)
    good = apex_state(cm.model, {"y": 1.5}, p)
    sim.stride(good, p)                 # calibrates the step of each phase
    first = sim.stride(good, p)
    steps, h = dict(sim._steps), dict(sim._h)
    for wild in ({"y": 1.5, "dalpha": 1e4}, {"y": 1.5, "dx": 1e3}):
        with pytest.raises(SimulationError):
            sim.stride(apex_state(cm.model, wild, p), p)
        assert sim._h == h
    again = sim.stride(good, p)
    assert sim._steps == steps
    np.testing.assert_array_equal(again.end, first.end)


def test_a_foot_dipping_below_the_ground_inside_one_step_touches_down_there(compiled):
    """A swing foot that grazes the ground (its height's minimum 1e-7 or 1e-10 below zero,
    the dip ~1e-3 long) inside one integration step of ~0.1 touches down at the dip: the
    event lies just before the minimum, where the height is zero and falling. (Both crossings
    inside one step used to hide the dip: the touchdown came a whole swing later.)"""
    from scipy.optimize import minimize_scalar

    from slipgen.modelinfo import leg_index

    cm = compiled("extended_slip_biped")
    m = cm.model
    p = np.array(m.param_vector(), float)
    pat = pattern_for(m, "events:TD_R LO_R Apex swap")
    sim = Simulator(cm, pat, tol=1e-12)
    names = m.state_names
    sim.stride(apex_state(m, {"y": 1.1, "dalpha_L": 0.2}, p), p)     # steps calibrated (~0.1)

    def foot(t, x):
        z, _ = sim.integrate(0, np.append(x, 0.0), p, t)
        legs = np.asarray(cm.functions["legs"](z[:m.nx], p)).ravel()
        return float(legs[leg_index(0, "foot_y")]), float(legs[leg_index(0, "foot_dy")])

    x0 = apex_state(m, {"y": 1.1, "alpha_R": -0.2, "dalpha_R": 2.0, "alpha_L": 0.3,
                        "dx": 0.3}, p)
    low = minimize_scalar(lambda t: foot(t, x0)[0], bounds=(0.0, 0.4), method="bounded",
                          options={"xatol": 1e-12})
    assert 0.05 < low.x < 0.3 and low.fun > 0
    for depth in (1e-7, 1e-10):
        x = x0.copy()
        x[names.index("y")] -= low.fun + depth
        td = sim.stride(x, p).events[0]
        assert td.name == "TD_R"
        assert low.x - 2e-3 < td.time < low.x
        h, dh = foot(td.time, x)
        assert abs(h) < 1e-12 and dh < 0


def test_a_crossing_step_holding_an_earlier_root_pair_yields_its_first_root():
    """A step whose end values bracket one root may hold three (H1 in the atlas: a foot's
    height crossing zero at 0.7025, rising again at 0.745 and falling at 0.7997 inside one
    step of 0.1, and the locator took the last). The search returns a point inside the dip,
    so the event is located at the first root; a step that falls through zero monotonically
    is left alone."""
    from slipgen.simulate import Simulator

    a, b, c = 0.7025, 0.745, 0.7997
    g = lambda t: -50.0 * (t - a) * (t - b) * (t - c)                       # noqa: E731
    dg = lambda t: -50.0 * ((t - b) * (t - c) + (t - a) * (t - c) + (t - a) * (t - b))  # noqa

    class Flow:                       # a phase flow whose state is the time, guard g(t)
        def event(self, z, d, hmax, newton=True):
            t = float(z[0]) + d
            return None, None, (d, g(t), dg(t), 0.0, 0.0)

    nodes = np.array([0.6, 0.7, 0.8])
    G, Gd = g(nodes), dg(nodes)
    assert G[0] > 0 and G[1] > 0 > G[2]          # the end values see one root in step 1
    Z, z = nodes[1:, None], nodes[:1]
    j, dip = Simulator._dip_crossing(Flow(), Z, z, G, Gd, 1, 2, 0.6, 0.1, 0.0)
    assert j == 1 and dip is not None
    gd_, _, d = dip
    assert gd_ <= 0 and a < 0.7 + d < b           # inside the dip: (0, d] holds root a only
    lin = np.array([0.2, 0.1, -0.1])              # falling through zero at a constant rate
    assert Simulator._dip_crossing(Flow(), Z, z, lin, -np.ones(3), 1, 2, 0.0, 0.1,
                                   0.0) == (1, None)


def test_a_step_from_an_apex_is_sampled_only_where_its_secant_disagrees_with_its_slopes():
    """A flight step from the apex (guard slope 0 there) falling to a touchdown at its end is
    monotone: no sample of the guard (it had cost Raff & Remy's check 7 calls a stride). The
    same zero slope with the guard ending barely positive and rising (g: 1 -> 0.02, g' 0 ->
    +1 in a step of 1) hides a dip below zero (its cubic Hermite interpolant reaches -0.034
    at u = 0.89): sampled, and the dip found."""
    from slipgen.rk import hermite_cubic
    from slipgen.simulate import Simulator

    def flow(ga, gpa, gb, gpb, h):
        class Flow:
            calls = 0

            def event(self, z, d, hmax, newton=True):
                Flow.calls += 1
                u = d / h
                c0, c1, c2, c3 = hermite_cubic(ga, gpa, gb, gpb, h)
                g = c0 + c1 * u + c2 * u ** 2 + c3 * u ** 3
                dg = (c1 + 2 * c2 * u + 3 * c3 * u ** 2) / h
                return None, None, (d, g, dg, 0.0, 0.0)
        return Flow()

    z, Z = np.zeros(1), np.ones((1, 1))
    fall = flow(0.5, 0.0, 0.0, -1.0, 1.0)            # y - l cos(alpha) from apex to TD
    assert Simulator._dip_crossing(fall, Z, z, np.array([0.5, 0.0]), np.array([0.0, -1.0]),
                                   0, 1, 0.0, 1.0, 0.0) == (0, None)
    assert fall.calls == 0
    hidden = flow(1.0, 0.0, 0.02, 1.0, 1.0)
    j, dip = Simulator._dip_crossing(hidden, Z, z, np.array([1.0, 0.02]),
                                     np.array([0.0, 1.0]), 1, 1, 0.0, 1.0, 0.0)
    assert hidden.calls > 0 and j == 0 and dip is not None and dip[0] <= 0


def _counting_chunks(sim):
    """Wrap the simulator's phase flows so that their chunk calls are counted."""
    calls = []
    for fl in sim.flows:
        def counted(K, z, h, tol, _f=fl.chunk):
            calls.append(K)
            return _f(K, z, h, tol)
        fl.chunk = counted
    return calls


def test_a_stride_given_its_durations_is_the_same_stride_in_fewer_chunks(compiled):
    """Chunks are sized to the steps a phase should take. A stride told its phase durations
    (expect, as the mesh check and re-meshing do) computes the same nodes, bit for bit, as one
    sized by the last stride's step counts, in fewer compiled calls; past the counts it knows,
    a phase's chunks double instead of going one step a call."""
    cm = compiled("nc_hopper")
    pat = gait_pattern(cm.model, "HP")
    p = cm.params()
    short, tall = (apex_state(cm.model, {"y": y}, p) for y in (1.3, 2.8))
    a, b = Simulator(cm, pat), Simulator(cm, pat)
    for s in (a, b):
        s.stride(short, p)                  # calibrates
        s.stride(short, p)                  # step counts of the short stride
    na, nb = _counting_chunks(a), _counting_chunks(b)
    ref = a.stride(tall, p)
    b.expect(np.diff([0.0] + [e.time for e in ref.events]))
    st = b.stride(tall, p)
    np.testing.assert_array_equal(st.end, ref.end)
    assert [e.time for e in st.events] == [e.time for e in ref.events]
    assert len(nb) < len(na) <= 16                 # one step a call would take 40 more
    assert b._durations is None                    # the hint serves one stride only


def test_a_phase_whose_length_bounded_its_calibration_keeps_a_larger_step(compiled):
    """Raff & Remy's SLIP hopping in place at y = 1.01: the flight phases end after a few
    steps of the calibration's first size, errors ~1e-7 of the tolerance. They keep the step
    that brings that error to 1e-3 of it, not the first one: a stride at y = 2 takes some 2.5x
    fewer flight steps, still meets the tolerance against a finer simulator, takes no step
    rejection in flight (its step is kept) and is repeated bit for bit."""
    cm = compiled("extended_slip_hopper")
    pat = gait_pattern(cm.model, "HP")
    p = cm.params({"k": 40.0, "omega_sq": 5.0})
    sim = Simulator(cm, pat)
    ts = sim._timescale(apex_state(cm.model, {"y": 1.01}, p), p)
    sim.stride(apex_state(cm.model, {"y": 1.01}, p), p)
    h = dict(sim._h)
    assert h[0] > 2 * 0.01 * ts and h[2] > 2 * 0.01 * ts      # 0.01 ts: the first step
    x2 = apex_state(cm.model, {"y": 2.0}, p)
    st = sim.stride(x2, p)
    assert sim._h[0] == h[0] and sim._h[2] == h[2]
    T_flight = st.events[0].time
    assert sim._steps[0] < 0.5 * T_flight / (0.01 * ts)
    np.testing.assert_array_equal(sim.stride(x2, p).end, st.end)
    fine = Simulator(cm, pat, tol=1e-14).stride(x2, p)
    assert np.max(np.abs(st.end - fine.end)) < 1e-10


def test_a_calibrating_stride_takes_chunks_once_its_step_stops_growing(compiled):
    """The calibrating stride goes one step a call while its step grows; at the bound its
    errors set, it takes chunks as a calibrated stride does (nc_hopper HP: under 30 compiled
    calls instead of ~80). The grid it leaves is fixed (the next two strides are the same bit
    for bit, their step sizes unchanged) and meets the tolerance against a finer simulator."""
    cm = compiled("nc_hopper")
    pat = gait_pattern(cm.model, "HP")
    p = cm.params()
    x0 = apex_state(cm.model, {"y": 1.5}, p)
    sim = Simulator(cm, pat)
    calls = _counting_chunks(sim)
    first = sim.stride(x0, p)
    assert len(calls) < 30
    h = dict(sim._h)
    second, third = sim.stride(x0, p), sim.stride(x0, p)
    assert sim._h == h
    np.testing.assert_array_equal(second.end, third.end)
    fine = Simulator(cm, pat, tol=1e-14).stride(x0, p)
    assert np.max(np.abs(first.end - fine.end)) < 1e-10
    assert np.max(np.abs(second.end - fine.end)) < 1e-10
