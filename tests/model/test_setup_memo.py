"""The set-up memo (memo.py): what one run computes is reused by the next runs of the process, and nothing changes.

- a run's outputs are bit-identical whether it runs first in a fresh process or after other runs (both orders);
- the results remembered under the balanced condition (model.balanced: without imbalances) are bit for bit those
  of the whole condition, so runs that differ only in their residual imbalance may share them;
- shared values are read-only, the tables stay bounded, and two simulators stepping in two threads with one shared
  discretisation give the samples of one alone.
"""

from __future__ import annotations

import gc
import subprocess
import sys
import threading
import weakref

import numpy as np
from compander_model.clearance import _static
from compander_model.contact import _quasi_static_q
from compander_model.mesh_excitation import MeshExcitation
from compander_model.model import balanced, build_assembly
from compander_model.params import load_parameters
from compander_model.simulator import DYNAMIC_STATES, OUTPUT_GROUPS, casing_noise_factor
from compander_model.stepper import van_loan

from compander_model import FaultSpec, Simulator, memo, process_noise

FS = 25600.0
RUN = r"""
import sys
import numpy as np
from compander_model.faults import FaultSpec
from compander_model.noise import NoiseConfig
from compander_model.params import load_parameters
from compander_model.scenario import Scenario, SetpointChange, plan_fault, run_scenario

FS, D = 25600.0, 0.08
N = round(D * FS)
NOISE = NoiseConfig(probe_white_m=0.2e-6, probe_ar_m=0.3e-6, speed_white_rad_s=0.01)
IMB = FaultSpec("imbalance", "pinion2", {"amount_kg_m": 2.63e-5})
SCENARIOS = {
    "healthy": Scenario(FS, D, seed=1, noise=NOISE),
    # the healthy run's seed (same residual imbalance, so the same discretisation first), an imbalance mid-run
    "imbalance": Scenario(FS, D, seed=1, noise=NOISE, faults=(plan_fault(IMB, D / 2, None, FS, N),)),
    "spall_bearing": Scenario(FS, D, seed=2, noise=NOISE, faults=(
        plan_fault(FaultSpec("tooth_spall", "pinion1", {"severity": 0.5, "tooth": 3.0}), 0.0, None, FS, N),
        plan_fault(FaultSpec("bearing", "pinion1_1", {"stiffness_factor": 0.7}), 0.02, 0.05, FS, N),
    )),
    "setpoint": Scenario(FS, D, seed=3, setpoints=(SetpointChange(0.02, 27.0, round(0.02 * FS)),)),
}


class Sink:
    def __init__(self):
        self.parts = {}

    def append(self, arrays, events):
        for group, a in arrays.items():
            self.parts.setdefault(group, []).append(np.array(a))


params = load_parameters()
out = {}
for name in sys.argv[2].split(","):
    sink = Sink()
    sim, _, _ = run_scenario(SCENARIOS[name], params, sink)
    out |= {f"{name}/{g}": np.concatenate(p, axis=-1) for g, p in sink.parts.items()}
    out[f"{name}/state"] = sim.state
np.savez(sys.argv[1], **out)
"""
ORDERS = ("healthy,imbalance,spall_bearing,setpoint", "setpoint,spall_bearing,imbalance,healthy")


def test_a_run_is_bit_identical_fresh_or_after_other_runs(tmp_path):
    results = []
    for k, order in enumerate(ORDERS):
        out = tmp_path / f"{k}.npz"
        subprocess.run([sys.executable, "-c", RUN, str(out), order], check=True, timeout=300)
        results.append(np.load(out))
    first, second = results
    assert set(first.files) == set(second.files) and len(first.files) >= 4 * 4
    for key in first.files:  # every scenario ran first (fresh) in one process and after the others in the other
        assert np.array_equal(first[key], second[key]), key
    assert np.ptp(first["imbalance/probes"]) > 0.0 and not np.array_equal(
        first["imbalance/probes"], first["healthy/probes"]
    )


def unbalanced_sim() -> Simulator:
    """A simulator whose condition carries a large imbalance fault on top of the residual imbalance."""
    sim = Simulator(load_parameters(), fs_hz=FS, seed=5)
    sim.inject(FaultSpec("imbalance", "bull_gear", {"amount_kg_m": 0.5}))
    sim.inject(FaultSpec("tooth_crack", "pinion2", {"severity": 0.3, "tooth": 2.0}))
    sim.advance(64)
    return sim


def test_balanced_results_are_those_of_the_whole_condition_bit_for_bit():
    sim = unbalanced_sim()
    params, cond, op = sim.params, sim._cond, sim.operating_point
    assert any(cond.imbalances.values()) and not any(balanced(cond).imbalances.values())
    assert np.array_equal(_quasi_static_q(params, cond, op), _quasi_static_q(params, balanced(cond), op))
    whole, bal = (
        _static(params, cond, op.speed_rad_s, op.coast),
        _static(params, balanced(cond), op.speed_rad_s, op.coast),
    )
    assert all(np.array_equal(whole[b][k], bal[b][k]) for b in whole for k in (0, 1))
    assert sim._refusal(cond, op.speed_rad_s) == sim._refusal(balanced(cond), op.speed_rad_s) == ""
    # process-noise factor: the whole condition's, computed here as the simulator did before the memo
    h = 1.0 / FS
    a, _ = sim._extended(cond)
    n_model = sim._c.shape[1]
    g = np.zeros((a.shape[0], len(process_noise.INPUT_NAMES)))
    g[:n_model] = process_noise.input_matrix(params, build_assembly(params, cond, op).M)
    _, qd = van_loan(a, g, process_noise.intensity(params, sim._process_scale), h)
    gamma, model_rank, _ = casing_noise_factor(qd, n_model, params["process.rank_rtol"])
    shared, ranks, _ = sim._process_gamma(h)
    assert np.array_equal(gamma, shared) and ranks == (model_rank, gamma.shape[1])
    # mesh excitation: built from the whole condition's system
    a_whole, c_whole = sim._extended(cond)
    own = MeshExcitation(params, cond, op, a_whole, c_whole, DYNAMIC_STATES, OUTPUT_GROUPS, FS)
    mine = sim._mesh_excitation()
    assert len(own.sources) == len(mine.sources) >= 2  # the regular ripple and the crack
    for s_own, s_mine in zip(own.sources, mine.sources, strict=True):
        assert np.array_equal(s_own.x_amp, s_mine.x_amp) and np.array_equal(s_own.y_amp, s_mine.y_amp)


def test_shared_values_are_read_only():
    sim = unbalanced_sim()
    disc, _ = sim._discretization()
    for arr in (disc.phi, disc.table, disc.phi_chunk, disc.gamma, sim._mesh_excitation().sources[0].x_amp):
        assert not arr.flags.writeable
    assert sim._discretization()[0] is disc  # shared, not rebuilt


def test_tables_stay_bounded_over_many_operating_points():
    params = load_parameters()
    sim = Simulator(params, fs_hz=FS, seed=1)
    top = sim.speed_setpoint_hz
    for k in range(12):  # 12 operating points: 12 discretisations and mesh excitations, many small entries
        sim.set_speed_setpoint(top * (0.6 + 0.03 * k))
        sim.prepare()
    for i in range(memo.MAX_ENTRIES + 10):
        memo.remember(params, "test", None, (i,), lambda: np.zeros(3))
    small, large = memo.sizes(params)
    assert small == memo.MAX_ENTRIES and large == memo.MAX_LARGE


def test_the_entries_die_with_their_parameter_set():
    """A mesh excitation refers back to its parameter set: the entries must still not keep it alive."""
    params = load_parameters()
    sim = Simulator(params, fs_hz=FS, seed=1)
    sim.advance(64)
    assert memo.sizes(params)[1] >= 2 and any(
        getattr(v, "_params", None) is params for v in vars(params)["_memo_tables"][True].values()
    )
    ref = weakref.ref(params)
    del sim, params
    gc.collect()
    assert ref() is None


def test_two_simulators_share_one_discretisation_across_threads():
    params = load_parameters()
    spec = FaultSpec("imbalance", "pinion1", {"amount_kg_m": 4e-5})
    sizes = (1000, 3001, 17, 4096, 2500, 777)  # partial chunks: the lazily filled power and split tables

    def run(sim, out):
        out.extend(sim.advance(n).probes for n in sizes)

    sims = [Simulator(params, fs_hz=FS, seed=4, faults=[spec]) for _ in range(2)]
    sims[0].prepare()  # the first discretisation, before both threads look for it
    outs = [[], []]
    threads = [threading.Thread(target=run, args=(s, o)) for s, o in zip(sims, outs, strict=True)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    alone = []
    run(Simulator(load_parameters(), fs_hz=FS, seed=4, faults=[spec]), alone)  # its own parameter set: nothing shared
    assert sims[0]._disc is sims[1]._disc
    for got in outs:
        assert len(got) == len(alone) and all(np.array_equal(g, a) for g, a in zip(got, alone, strict=True))
