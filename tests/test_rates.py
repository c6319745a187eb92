"""The rate evaluation (`physics.rates`) against values recorded from its earlier, unfused form:
every near-bed option of the consistent scheme and the k17 scheme's Laplacian form, on the suite's
small channel (float64, see conftest), sheared and disordered, with a wake so that every factor
of the mixing length is exercised.

The recorded numbers are projections sum_i w_i a_i of each output array a onto three seeded
random weights (the arrays themselves would be 520 x 2 numbers each); they were computed by the
code before the pass-2 Laplacian coefficients were rearranged and the zero stress sums of the
consistent Laplacian form dropped, and any change beyond round-off moves them.
"""

import jax
import numpy as np
import pytest
from conftest import SMALL_CHANNEL

import jaxsph
from jaxsph import ghosts
from jaxsph.physics.rates import acceleration_terms, compute_rates, drift_rates

OPTIONS = {
    "default": dict(scheme="consistent"),  # no-slip wall, Laplacian SPS form, 2-point drag
    "noslip-divergence": dict(scheme="consistent", sps="divergence"),
    "spec-era": dict(scheme="consistent", wall="dummy", sps="divergence", drag_points=1),
    "k17-laplacian": dict(scheme="k17", sps="laplacian"),
}
WEIGHTS = 3  # projections per array


def projections(tree):
    """{name: [WEIGHTS] projections} of a dict of arrays, each onto seeded weights of its shape."""
    out = {}
    for name, a in tree.items():
        if a is None:
            continue
        a = np.asarray(a, np.float64)
        rng = np.random.default_rng(a.size)
        out[name] = [float(np.sum(rng.standard_normal(a.shape) * a)) for _ in range(WEIGHTS)]
    return out


def evaluate(name):
    """The projections of compute_rates, acceleration_terms and (option "default") drift_rates
    (dt = 1e-4 s) of option `name`, on the small channel with u = 2 z, a 0.2 d_p disordered
    start and Pi = 0.2."""
    sc = jaxsph.channel(**SMALL_CHANNEL, velocity=lambda z: 2.0 * z, jitter=0.2, wake=0.2,
                        **OPTIONS[name])
    nbrs = jax.jit(ghosts.build, static_argnums=3)(sc.state.pos, sc.tags, sc.params, sc.cfg)
    assert not int(nbrs.flags)
    args = (sc.state, sc.tags, nbrs, sc.params, sc.cfg)
    rates = jax.jit(compute_rates, static_argnums=4)(*args)
    terms = jax.jit(acceleration_terms, static_argnums=4)(*args)
    out = projections(rates._asdict())
    out.update(projections({f"term_{k}": v for k, v in terms.items()}))
    if name == "default":  # (the leapfrog's evaluation; one option keeps the test short)
        rho, drift = jax.jit(drift_rates, static_argnums=4)(*args, 1e-4)
        out.update(projections({f"drift_{k}": v for k, v in drift._asdict().items()}))
        out["drift_rho"] = projections({"rho": rho - 1000.0})["rho"]
    return out


RECORDED = {  # by the code of commit 89e7cad (before the rearrangement), this test's evaluate()
    'default': {
        'drho': [-211.25874494081114, 218.798225447571, 49.47353620228291],
        'acc': [1.483197927037461, -0.29811814228722955, -0.29905587353650637],
        'nu_t': [-0.0011656030529790516, 0.0008691580112793434, 0.001839922232077672],
        'grad_u': [46.651835368892314, -11.522445120518473, -42.30950263374449],
        'tau': [-0.0016096616324704522, -0.0032370370146213015, 0.0008326873023742174],
        'drag': [-0.03218615581025756, 0.011762127576655424, 0.0210730730378495],
        'grad_c': [505.6707033280529, 1534.591987660393, 201.84120102344502],
        'drift_drho': [-211.25874494081114, 218.798225447571, 49.47353620228291],
        'drift_acc': [0.24253058752317402, 1.4141972824714606, -0.09849834727455142],
        'drift_nu_t': [-0.0011656030529790516, 0.0008691580112793434, 0.001839922232077672],
        'drift_grad_u': [46.651835368892314, -11.522445120518473, -42.30950263374449],
        'drift_tau': [-0.0016096616324704522, -0.0032370370146213015, 0.0008326873023742174],
        'drift_drag': [-0.03218615581025756, 0.011762127576655424, 0.0210730730378495],
        'drift_grad_c': [505.6707033280529, 1534.591987660393, 201.84120102344502],
        'drift_rho': [-24.256894910709374, -25.41547789637051, -6.874252973261498],
        'term_drag': [-0.03218615581025756, 0.011762127576655424, 0.0210730730378495],
        'term_laminar': [-0.008079469413253252, 0.004968358401774869, 0.0024582910370375567],
        'term_pressure': [-425.7505541947768, -342.93411380113184, -404.1437828502836],
        'term_sps': [-0.015937561781598553, 0.1324514130007265, 0.01800792679884914],
    },
    'noslip-divergence': {
        'drho': [-211.25874494081114, 218.798225447571, 49.47353620228291],
        'acc': [1.4396089929497835, -0.29565802262875324, -0.38327535903397875],
        'nu_t': [-0.0011656030529790516, 0.0008691580112793434, 0.001839922232077672],
        'grad_u': [46.651835368892314, -11.522445120518473, -42.30950263374449],
        'tau': [-0.0016096616324704522, -0.0032370370146213015, 0.0008326873023742174],
        'drag': [-0.03218615581025756, 0.011762127576655424, 0.0210730730378495],
        'grad_c': [505.6707033280529, 1534.591987660393, 201.84120102344502],
        'drift_drho': [-211.25874494081114, 218.798225447571, 49.47353620228291],
        'drift_acc': [0.19894247186300013, 1.4166575000758497, -0.18271800957651552],
        'drift_nu_t': [-0.0011656030529790516, 0.0008691580112793434, 0.001839922232077672],
        'drift_grad_u': [46.651835368892314, -11.522445120518473, -42.30950263374449],
        'drift_tau': [-0.0016096616324704522, -0.0032370370146213015, 0.0008326873023742174],
        'drift_drag': [-0.03218615581025756, 0.011762127576655424, 0.0210730730378495],
        'drift_grad_c': [505.6707033280529, 1534.591987660393, 201.84120102344502],
        'drift_rho': [-24.256894910709374, -25.41547789637051, -6.874252973261498],
        'term_drag': [-0.03218615581025756, 0.011762127576655424, 0.0210730730378495],
        'term_laminar': [-0.007445616007852162, 0.004964003054651565, 0.0023830679412596865],
        'term_pressure': [-425.7505541947768, -342.93411380113184, -404.1437828502836],
        'term_sps': [-0.06016034927468676, 0.13491588800633172, -0.06613633560288198],
    },
    'spec-era': {
        'drho': [-192.3474244647763, 135.63754549537217, 32.30225728956362],
        'acc': [1.5191198162706103, -0.3016291212995836, -0.42182407475870476],
        'nu_t': [-0.0011193501585566516, 0.0007007937983070848, 0.001830223818735761],
        'grad_u': [41.57224424470266, -15.459758225731653, -43.616017786149996],
        'tau': [-0.001418415719682702, -0.0030804731534031416, 0.0010115126188102006],
        'drag': [-0.024459259130686674, 0.01484190188740596, -0.007000865086897325],
        'grad_c': [505.6707033280503, 1534.591987660394, 201.84120102344457],
        'drift_drho': [-192.3474244647763, 135.63754549537217, 32.30225728956362],
        'drift_acc': [1.2644159248444982, 0.5517830360007642, -0.4358690476586174],
        'drift_nu_t': [-0.0011193501585566516, 0.0007007937983070848, 0.001830223818735761],
        'drift_grad_u': [41.57224424470266, -15.459758225731653, -43.616017786149996],
        'drift_tau': [-0.001418415719682702, -0.0030804731534031416, 0.0010115126188102006],
        'drift_drag': [-0.024459259130686674, 0.01484190188740596, -0.007000865086897325],
        'drift_grad_c': [505.6707033280503, 1534.591987660394, 201.84120102344457],
        'drift_rho': [-24.255003778662743, -25.423793964365515, -6.875970101151488],
        'term_drag': [-0.024459259130686674, 0.01484190188740596, -0.007000865086897325],
        'term_laminar': [-0.00781492145453774, 0.005088711609899179, 0.0024496920308231416],
        'term_pressure': [-425.75055419476746, -342.93411380113537, -404.1437828502832],
        'term_sps': [0.011992882803997018, 0.1257403064729742, -0.07667773729284239],
    },
    'k17-laplacian': {
        'drho': [-1272.7849909100391, 4467.353378152302, 338.3762268510453],
        'acc': [87.19469203021198, -530.8975450034302, 186.95356762468316],
        'nu_t': [-0.0011238079685164067, 0.0007355821432254571, 0.001860415551445401],
        'grad_u': [38.54071986586146, -17.376356470550473, -45.716027111843715],
        'tau': [-0.0011878685911583097, -0.003252755375359121, 0.0007846959065571865],
        'drag': [-0.024459259130686674, 0.01484190188740596, -0.007000865086897325],
        'drift_drho': [-1272.7849909100391, 4467.353378152302, 338.3762268510453],
        'drift_acc': [89.03873878229497, -529.6774687839322, 195.23285804187424],
        'drift_nu_t': [-0.0011238079685164067, 0.0007355821432254571, 0.001860415551445401],
        'drift_grad_u': [38.54071986586146, -17.376356470550473, -45.716027111843715],
        'drift_tau': [-0.0011878685911583097, -0.003252755375359121, 0.0007846959065571865],
        'drift_drag': [-0.024459259130686674, 0.01484190188740596, -0.007000865086897325],
        'drift_rho': [-21.79923084327949, -25.7316309980215, -8.896310919842758],
        'term_drag': [-0.024459259130686674, 0.01484190188740596, -0.007000865086897325],
        'term_laminar': [-0.015877178599296084, 0.007922457679949918, 0.006121255206986716],
        'term_pressure': [-340.0440900171972, -873.5779913452698, -216.90844361521252],
        'term_sps': [-0.010836823680097543, 0.17086822240680732, 0.059703163902114186],
    },
}


@pytest.mark.parametrize("name", list(OPTIONS))
def test_rates_equal_their_recorded_values_to_round_off(name):
    got = evaluate(name)
    ref = {k: v for k, v in RECORDED[name].items() if k in got}  # (drift_*: default only)
    assert set(got) == set(ref) and len(ref) >= 10
    for k, want in ref.items():
        # round-off of float64 sums over 520 particles; the scale is each array's projections
        scale = max(abs(v) for v in want) + 1e-30
        np.testing.assert_allclose(got[k], want, rtol=0, atol=1e-9 * scale, err_msg=k)
