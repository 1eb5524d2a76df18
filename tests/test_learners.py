"""RBCIL (Algorithm 1), EBCIL, recall, teachers, persistence and batch baselines (Sec. IV, V-A3)."""
import copy
import dataclasses
import math

import pytest
import torch

from cimodel import LearnerConfig, RankedConcept
from cimodel.memory import ModelRef
from cimodel.recall import Recognition

from cimodel.baselines import BatchBoth, BatchConceptual, BatchPerceptual
from cimodel.clustering import Cluster, ClusterPlan
import cimodel.learners.base as base
from cimodel.learners import (EBCIL, RBCIL, InteractiveTeacher, MemoryFileError, ScriptedTeacher, SimulatedTeacher,
                              TeacherError, plot_gesture)
from cimodel.memory import Exemplar, Prototype
from cimodel.hmm.serialization import atomic_save

N_STATES = 6  # tests use 6 states and short sequences to stay fast; the benchmark uses the paper's 10




def _path(kind, s):
    if kind == "A0":  # arc over the top
        x, y = -torch.cos(math.pi * s), torch.sin(math.pi * s)
    elif kind == "B0":  # circle
        x, y = torch.cos(2 * math.pi * s), torch.sin(2 * math.pi * s)
    elif kind == "B1":  # straight diagonal stroke: a perceptually different variant of concept B
        x, y = s, -s
    elif kind == "C0":  # wave
        x, y = 2 * s, 0.5 * torch.sin(2 * math.pi * s)
    else:
        raise KeyError(kind)
    return torch.stack([x, y], 1)


def demo(kind, T, g, noise=0.05):
    s = torch.linspace(0, 1, T + 1, dtype=torch.float64)
    p = _path(kind, s) * (0.9 + 0.2 * torch.rand((), generator=g, dtype=torch.float64))
    return p.diff(dim=0) * (T / 10) + noise * torch.randn(T, 2, generator=g, dtype=torch.float64)


def make_stream(seed=0, n=8, kinds=("A0", "B0", "B1", "C0")):
    """(x, concept label, variant) triples: 3 concepts, concept B with two clearly different variants."""
    g = torch.Generator().manual_seed(seed)
    items = [k for k in kinds for _ in range(n)]
    order = torch.randperm(len(items), generator=g).tolist()
    return [(demo(items[i], int(torch.randint(30, 46, (1,), generator=g)), g), items[i][0], items[i]) for i in order]


def run_rbcil(stream, **kw):
    """Algorithm 1 read literally (the paper's reading of every open point) unless ``kw`` says otherwise."""
    learner = RBCIL(LearnerConfig.paper(2, n_states=N_STATES, **kw))
    teacher = SimulatedTeacher()
    for x, c, _ in stream:
        learner.observe(x, teacher.judging(c))
    return learner, teacher


@pytest.fixture(scope="module")
def stream():
    return make_stream(0)


@pytest.fixture(scope="module")
def trained(stream):
    return run_rbcil(stream, seed=0)


def _ll(model, seqs):
    """log-likelihoods without autograd."""
    with torch.no_grad():
        return model.log_likelihood(seqs)


def _g(seed=1):
    return torch.Generator().manual_seed(seed)


# --------------------------------------------------------------------------- Algorithm 1 branches
def test_first_demo_founds_concept_lines_22_24():
    learner = RBCIL(2, n_states=N_STATES)
    t = ScriptedTeacher([])
    x = demo("A0", 35, _g())
    rec = learner.observe(x, t)
    assert t.asked == [] and t.founded == [rec.concept] == [0]
    assert rec.created_concept and rec.branch == "new_concept" and rec.n_tries == 0 and rec.first_reward == -1
    mem = learner.memory
    assert (mem.wm_size, mem.ltm_size, mem.n_concepts, mem.n_perceptual) == (1, 1, 1, 0)
    assert [p.kind for p in mem.ltm] == ["conceptual"]
    assert mem.c_W == {0: 0} and list(mem.c_L.values()) == [0]
    assert torch.equal(mem.a_y[0], x)  # no action, no motor_inverse: a_y is x itself
    # an explicit action and a motor inverse are stored as a_y (line 22)
    act = torch.randn(20, 4, dtype=torch.float64)
    learner.observe(demo("B0", 35, _g(2)), ScriptedTeacher([-1]), action=act)
    assert torch.equal(learner.memory.a_y[1], act)
    inv = RBCIL(2, n_states=N_STATES, motor_inverse=lambda x: x[:, :1] * 2)
    inv.observe(x, ScriptedTeacher([]))
    assert torch.equal(inv.memory.a_y[0], x[:, :1] * 2)


def _three_concepts(**kw):
    learner = RBCIL(LearnerConfig.paper(2, n_states=N_STATES, **kw))
    g = _g(3)
    for k, kind in enumerate(("A0", "B0", "C0")):
        learner.observe(demo(kind, 38, g), ScriptedTeacher([-1] * k))
    assert learner.memory.n_concepts == 3
    return learner, g


def test_all_punished_makes_new_concept_and_y_tried_follows_likelihood():
    learner, g = _three_concepts()
    x = demo("C0", 40, g)
    conc = {p.concept: p.model for p in learner.memory.ltm if p.kind == "conceptual"}
    with torch.no_grad():
        ll = {y: float(m.log_likelihood([x])[0]) for y, m in conc.items()}
    expected = sorted(ll, key=lambda y: -ll[y])
    t = ScriptedTeacher([-1, -1, -1])
    before = learner.memory.n_concepts
    rec = learner.observe(x, t)
    assert t.asked == expected == rec.tried  # line 1 repeated via line 19, in likelihood order
    assert rec.created_concept and rec.concept == before and t.founded == [before]
    assert rec.n_tries == 3 and rec.first_reward == -1


def test_reward_on_conceptual_without_perceptual_stores_exemplar_lines_14_17_then_10_12():
    learner, g = _three_concepts()
    x = demo("C0", 40, g)
    wm, n_seq = learner.memory.wm_size, len(learner.memory.ltm.conceptual(2).sequences)
    rec = learner.observe(x, ScriptedTeacher({2: 1}))
    assert rec.concept == 2 and not rec.created_concept and rec.branch == "exemplar"
    assert rec.winning_model.startswith("conceptual")
    assert learner.memory.wm_size == wm + 1 and learner.memory.c_W[max(learner.memory.c_W)] == 2
    assert len(learner.memory.ltm.conceptual(2).sequences) == n_seq + 1  # line 11
    # a wrong first guess then reward: first_reward -1, 2 tries, rewarded concept learnt
    t = ScriptedTeacher({0: 1})
    rec2 = learner.observe(demo("C0", 40, g), t)
    assert rec2.concept == 0 and rec2.first_reward == -1 and rec2.n_tries == len(t.asked) >= 2
    assert t.asked[-1] == 0 and t.asked[0] == 2


def _until_prototype(learner, kind, concept, g, limit=12):
    recs = []
    for _ in range(limit):
        recs.append(learner.observe(demo(kind, 38, g), ScriptedTeacher({concept: 1})))
        if learner.memory.ltm.perceptual(concept):
            return recs
    raise AssertionError("no perceptual prototype formed")


def test_try_clustering_threshold_creates_prototype_and_consumes_exemplars():
    learner, g = _three_concepts()
    recs = _until_prototype(learner, "A0", 0, g)
    n_ex = [1 + k + 1 for k in range(len(recs))]  # exemplars of concept 0 after each step without consumption
    for r, n in zip(recs, n_ex):
        assert r.clustered == (n > 3)  # Try_Clustering only when #exemplars > Num_th
    last = recs[-1]
    assert last.prototypes_created == 1 and last.exemplars_consumed >= 3
    proto = learner.memory.ltm.perceptual(0)[0]
    assert len(proto.sequences) == last.exemplars_consumed
    assert len(learner.memory.wm.of_concept(0)) == n_ex[-1] - last.exemplars_consumed
    ll = _ll(proto.model, proto.sequences)
    assert proto.ll_min == pytest.approx(float(ll.min()))  # ll_min = min log-likelihood of its sequences


@pytest.mark.parametrize("conceptual_update", ["new_exemplars", "all"])
def test_absorb_branch_lines_6_8_and_ll_min_update(conceptual_update):
    learner, g = _three_concepts(conceptual_update=conceptual_update)
    _until_prototype(learner, "A0", 0, g)
    proto = learner.memory.ltm.perceptual(0)[0]
    x = proto.sequences[0].clone()  # log P(x|proto) >= ll_min by construction
    wm, n_seq = learner.memory.wm_size, len(proto.sequences)
    conc_n = len(learner.memory.ltm.conceptual(0).sequences)
    rec = learner.observe(x, ScriptedTeacher({0: 1}))
    assert rec.branch == "absorbed" and rec.concept == 0 and rec.winning_model == f"perceptual:{proto.id}"
    assert learner.memory.wm_size == wm and len(proto.sequences) == n_seq + 1
    assert proto.ll_min == pytest.approx(float(_ll(proto.model, proto.sequences).min()))
    assert len(learner.memory.ltm.conceptual(0).sequences) == conc_n + (conceptual_update == "all")


def test_low_likelihood_rewarded_demo_becomes_exemplar_lines_9_12():
    learner, g = _three_concepts()
    _until_prototype(learner, "A0", 0, g)
    proto = learner.memory.ltm.perceptual(0)[0]
    x = demo("B1", 38, g)  # perceptually unlike the prototype, but the teacher says it is concept 0
    assert learner._ll_value(float(_ll(proto.model, [x])[0]), 38) < proto.ll_min
    wm = learner.memory.wm_size
    rec = learner.observe(x, ScriptedTeacher({0: 1}))
    assert rec.branch == "exemplar" and learner.memory.wm_size >= wm + 1 - rec.exemplars_consumed


def test_cluster_plan_application_update_and_merge(monkeypatch):
    learner, g = _three_concepts()
    _until_prototype(learner, "A0", 0, g)
    mem = learner.memory
    # a second perceptual prototype of concept 0 and a few exemplars
    learner._try_clustering  # noqa: B018 (exists)
    extra = learner._fit_groups([[demo("A0", 38, g) for _ in range(3)]])[0]
    p2 = Prototype(mem.new_model_id(), 0, "perceptual", extra, [demo("A0", 38, g)], None, 0)
    mem.ltm.add(p2)
    for _ in range(4):
        xs = demo("A0", 38, g)
        mem.wm.add(Exemplar(mem.new_model_id(), 0, learner._fit_groups([[xs]])[0], xs, 0))
    exs = sorted(mem.wm.of_concept(0), key=lambda e: e.id)
    protos = sorted(mem.ltm.perceptual(0), key=lambda p: p.id)
    ne = len(exs)
    # elements order in _try_clustering: exemplars then perceptual prototypes
    plan = ClusterPlan(0.0, (), (Cluster((0, ne, ne + 1), (0,), (ne, ne + 1), 0.0),
                                 Cluster((1, 2), (1, 2), (), 0.0)))
    monkeypatch.setattr(base, "plan_clusters", lambda *a, **k: plan)
    old_ids = {p.id for p in protos}
    seqs = sum(len(p.sequences) for p in protos) + 1
    res = learner._try_clustering(0, 99)
    assert res.merged == 1 and res.consumed == 3
    now = mem.ltm.perceptual(0)
    assert not old_ids & {p.id for p in now} and len(now) == 2  # two old merged into one, plus one new
    merged = max(now, key=lambda p: len(p.sequences))
    assert len(merged.sequences) == seqs
    assert {e.id for e in mem.wm.of_concept(0)} == {e.id for e in exs[3:]}
    assert merged.ll_min == pytest.approx(float(_ll(merged.model, merged.sequences).min()))


def test_one_settings_object_with_keyword_overrides():
    learner = RBCIL(n_features=2, k_cutoff=0.9)
    assert learner.config == LearnerConfig(n_features=2, k_cutoff=0.9) == RBCIL(2, k_cutoff=0.9).config
    assert learner.config.covariance_type == "diag" and learner.config.min_covar == 1e-3  # LearnerConfig defaults
    cfg = LearnerConfig(n_features=2, n_states=N_STATES, seed=4)
    again = RBCIL(cfg, seed=5)
    assert again.config == dataclasses.replace(cfg, seed=5) and cfg.seed == 4  # overrides make a copy
    assert EBCIL(cfg).config is cfg
    with pytest.raises(dataclasses.FrozenInstanceError):
        cfg.seed = 1
    with pytest.raises(TypeError, match="unknown learner setting"):
        RBCIL(2, n_sates=3)
    with pytest.raises(TypeError, match="n_features"):
        RBCIL(2, n_features=2)
    with pytest.raises(ValueError, match="min_covar"):
        LearnerConfig(n_features=2, min_covar=0.0)
    assert RBCIL(2, dtype=torch.float32).config.dtype == "float32"


def test_rank_concepts_is_the_order_observe_performs(trained, stream):
    learner, _ = trained
    x = make_stream(21, n=1)[0][0]
    snap, n_hist = learner.memory.snapshot(), len(learner.history)
    ranking = learner.rank_concepts(x)
    assert learner.memory.snapshot() == snap and len(learner.history) == n_hist  # nothing learnt
    assert all(isinstance(r, RankedConcept) for r in ranking)
    assert sorted(r.concept for r in ranking) == sorted(learner.memory.concepts)
    assert [r.log_likelihood for r in ranking] == sorted((r.log_likelihood for r in ranking), reverse=True)
    rec = learner.recognize(x)  # eq. 3's winner is line 1's first concept
    assert (ranking[0].concept, ranking[0].model, ranking[0].log_likelihood) == (rec.concept, rec.model, rec.score)
    t = ScriptedTeacher([-1] * len(ranking))
    copy.deepcopy(learner).observe(x, t)
    assert t.asked == [r.concept for r in ranking]  # lines 1-5 and 19 perform them in this order
    with pytest.raises(ValueError, match="frame"):
        learner.rank_concepts(torch.zeros(1, 2, dtype=torch.float64))


# --------------------------------------------------------------------------- known structure, EBCIL, variant
def test_known_structure_recovered(trained, stream):
    learner, teacher = trained
    mem = learner.memory
    labels = {}
    for r, (_, c, _) in zip(learner.history, stream):
        labels.setdefault(r.concept, set()).add(c)
    assert all(len(s) == 1 for s in labels.values())  # no concept spans two labels
    assert mem.n_concepts == 3
    variant_of = {}
    for x, _, v in stream:
        variant_of[tuple(x.flatten()[:6].tolist())] = v
    per_label = {}
    for p in mem.ltm.perceptual():
        vs = {variant_of[tuple(s.flatten()[:6].tolist())] for s in p.sequences}
        assert len(vs) == 1  # each perceptual prototype encodes one variant
        per_label.setdefault(teacher.concept_labels[p.concept], set()).update(vs)
        per_label.setdefault(("n", teacher.concept_labels[p.concept]), []).append(p.id)
    assert {k: len(v) for k, v in per_label.items() if isinstance(k, tuple)} == {("n", "A"): 1, ("n", "B"): 2, ("n", "C"): 1}
    assert per_label["B"] == {"B0", "B1"}
    # recall on held-out demonstrations (eqs. 2-3)
    test = make_stream(100, n=3)
    recs = learner.recognize_batch([x for x, _, _ in test])
    acc = sum(teacher.concept_labels[r.concept] == c for r, (_, c, _) in zip(recs, test)) / len(test)
    assert acc >= 0.9


def test_ebcil_with_perfect_recogniser_reaches_same_concepts(trained, stream):
    rb, _ = trained
    eb = EBCIL(LearnerConfig.paper(2, n_states=N_STATES, seed=0), effect_recognizer=lambda e: e["face"])
    recs = [eb.observe(x, {"face": c}) for x, c, _ in stream]
    part = lambda hist: sorted(sorted(i for i, r in enumerate(hist) if r.concept == y) for y in {r.concept for r in hist})
    assert part(recs) == part(rb.history)
    assert eb.memory.n_perceptual == rb.memory.n_perceptual
    assert set(eb.memory.concept_labels.values()) == {"A", "B", "C"}
    assert sum(r.first_reward for r in recs[-10:]) >= 8  # recognised before learning, late in the stream
    with pytest.raises(ValueError, match="effect label"):
        eb.observe(stream[0][0], {"face": 3.5})


def test_variant_without_conceptual_prototypes_earns_less_early_reward(trained, stream):
    with_cp, _ = trained
    without, _ = run_rbcil(stream, seed=0, conceptual_prototypes=False)
    assert all(p.kind == "perceptual" for p in without.memory.ltm)
    first = lambda l, n=20: sum(r.first_reward for r in l.history[:n])
    assert first(without) < first(with_cp)
    assert without.memory.n_concepts == 3


# --------------------------------------------------------------------------- recall and regeneration
def test_recognize_modes_batch_and_regenerate(trained, stream):
    learner, teacher = trained
    xs = [x for x, _, _ in make_stream(7, n=2)]
    batch = learner.recognize_batch(xs)
    single = [learner.recognize(x) for x in xs]
    assert [(r.concept, r.model) for r in batch] == [(r.concept, r.model) for r in single]
    for r in batch:
        for y, v in r.scores.items():  # eq. 2: per-concept max over its models
            assert v == max(ll for ref, ll in r.log_likelihoods.items() if learner.memory.model(ref).concept == y)
        assert r.concept == max(r.scores, key=r.scores.get)  # eq. 3
    perc = learner.recognize(xs[0], using="perceptual")
    assert {ref.kind for ref in perc.log_likelihoods} == {"perceptual"}
    allm = learner.recognize(xs[0], using="prototypes+exemplars")
    assert len(allm.log_likelihoods) == learner.memory.ltm_size + learner.memory.wm_size
    with pytest.raises(ValueError, match="recognition mode"):
        learner.recognize(xs[0], using="everything")
    reg = learner.regenerate(perc)
    assert reg.kind == "perceptual_prototype" and reg.model == perc.model and reg.trajectory.shape[1] == 2
    reg_c = learner.regenerate(perc.concept, length=50)
    assert reg_c.kind == "perceptual_prototype" and reg_c.trajectory.shape == (50, 2)
    fresh = RBCIL(2, n_states=N_STATES)
    act = torch.ones(10, 4, dtype=torch.float64)
    fresh.observe(xs[0], ScriptedTeacher([]), action=act)
    r = fresh.regenerate(fresh.recognize(xs[1]))
    assert r.kind == "motor_program" and torch.equal(r.trajectory, act)
    with pytest.raises(ValueError, match="unknown concept"):
        fresh.regenerate(5)


# --------------------------------------------------------------------------- bad input, teachers, determinism
BAD = {
    "wrong dimension": torch.zeros(30, 3, dtype=torch.float64),
    "NaN": torch.full((30, 2), float("nan"), dtype=torch.float64),
    "Inf": torch.tensor([[0.0, float("inf")]] * 30, dtype=torch.float64),
    "zero length": torch.zeros(0, 2, dtype=torch.float64),
    "one frame": torch.zeros(1, 2, dtype=torch.float64),
    "1-D": torch.zeros(30, dtype=torch.float64),
    "not a tensor": [[0.0, 0.0]] * 30,
}


@pytest.mark.parametrize("name", list(BAD))
@pytest.mark.parametrize("cls", [RBCIL, EBCIL])
def test_bad_observation_rejected_before_memory_changes(trained, name, cls):
    learner, teacher = trained
    if cls is EBCIL:
        learner = EBCIL(2, n_states=N_STATES)
        learner.observe(demo("A0", 30, _g()), "A")
    snap, n_hist = learner.memory.snapshot(), len(learner.history)
    arg = teacher.judging("A") if cls is RBCIL else "A"
    with pytest.raises(ValueError):
        learner.observe(BAD[name], arg)
    assert learner.memory.snapshot() == snap and len(learner.history) == n_hist


def test_bad_action_teacher_and_motor_inverse_rejected_without_change():
    learner, g = _three_concepts()
    x = demo("A0", 35, g)
    snap = learner.memory.snapshot()
    with pytest.raises(ValueError, match="action"):
        learner.observe(x, ScriptedTeacher([1]), action=torch.tensor([[float("nan")]]))
    for answer in (0, True, "yes", 2, None, 0.5):
        with pytest.raises(TeacherError):
            learner.observe(x, ScriptedTeacher([answer]))
        assert learner.memory.snapshot() == snap
    with pytest.raises(TeacherError, match="callable"):
        learner.observe(x, 1)
    bad_inv = RBCIL(2, n_states=N_STATES, motor_inverse=lambda x: x * float("nan"))
    with pytest.raises(ValueError, match="motor_inverse"):
        bad_inv.observe(x, ScriptedTeacher([]))
    assert bad_inv.memory.n_concepts == 0 and bad_inv.memory.wm_size == 0
    assert learner.memory.snapshot() == snap and len(learner.history) == 3
    with pytest.raises(TeacherError, match="never founded"):
        SimulatedTeacher().judging("A")(0)
    with pytest.raises(ValueError, match="k_cutoff|update_mode"):
        RBCIL(2, update_mode="sometimes")


def test_interactive_teacher_asks_and_parses():
    learner, g = _three_concepts()
    answers = iter(["maybe", " Y "])
    prompts, shown = [], []
    t = InteractiveTeacher(learner, show=lambda c, r: shown.append((c, r.kind)),
                           input=lambda p: (prompts.append(p), next(answers))[1])
    assert t(1) == 1 and len(prompts) == 2 and "concept 1" in prompts[0] and "frames" in prompts[0]
    assert shown == [(1, "motor_program")]
    assert InteractiveTeacher(input=lambda p: "no")(0) == -1
    # bound by RBCIL.observe: the prompt then describes the performed gesture
    seen = []
    bound = InteractiveTeacher(input=lambda p: (seen.append(p), "n")[1])
    rec = learner.observe(demo("B1", 30, g), bound)
    assert bound.learner is learner and rec.created_concept and len(seen) == 3 and "frames" in seen[0]
    with pytest.raises(TeacherError):
        InteractiveTeacher(input=lambda p: "?", max_attempts=2)(0)


def test_same_seed_identical_run(stream):
    short = stream[:14]
    a, _ = run_rbcil(short, seed=5)
    b, _ = run_rbcil(short, seed=5)
    assert [r.to_dict() for r in a.history] == [r.to_dict() for r in b.history]
    assert a.memory.snapshot() == b.memory.snapshot()
    for pa, pb in zip(sorted(a.memory.ltm, key=lambda p: p.id), sorted(b.memory.ltm, key=lambda p: p.id)):
        assert torch.equal(pa.model.means.detach(), pb.model.means.detach())
    x = stream[20][0]
    assert a.recognize(x).log_likelihoods == b.recognize(x).log_likelihoods


# --------------------------------------------------------------------------- persistence
def test_save_load_round_trip_and_continue(trained, stream, tmp_path):
    learner, teacher = trained
    path = tmp_path / "memory.pt"
    learner.save(path)
    loaded = RBCIL.load(path)
    assert loaded.memory.snapshot() == learner.memory.snapshot()
    assert [r.to_dict() for r in loaded.history] == [r.to_dict() for r in learner.history]
    assert loaded.config == learner.config
    xs = [x for x, _, _ in make_stream(9, n=1)]
    for ra, rb in zip(learner.recognize_batch(xs), loaded.recognize_batch(xs)):
        assert ra.concept == rb.concept and ra.log_likelihoods == pytest.approx(rb.log_likelihoods)
    # both continue identically (copies, so the module fixture is not changed)
    a = RBCIL.load(path)
    ta, tb = SimulatedTeacher(teacher.concept_labels), SimulatedTeacher(teacher.concept_labels)
    for x, c, _ in make_stream(11, n=1):
        assert a.observe(x, ta.judging(c)).to_dict() == loaded.observe(x, tb.judging(c)).to_dict()
    assert a.memory.snapshot() == loaded.memory.snapshot()


def test_corrupt_memory_files_fail_cleanly(trained, tmp_path):
    learner, _ = trained
    good = tmp_path / "good.pt"
    learner.save(good)
    raw = good.read_bytes()
    (tmp_path / "trunc.pt").write_bytes(raw[: len(raw) // 2])
    (tmp_path / "junk.pt").write_bytes(b"\x00not a torch file" * 10)
    torch.save({"format": "something else"}, tmp_path / "foreign.pt")
    payload = torch.load(good, weights_only=True)
    payload["version"] = 99
    atomic_save(payload, tmp_path / "future.pt")
    payload["version"] = 1
    payload["memory"]["exemplars"][0]["concept"] = 12345
    atomic_save(payload, tmp_path / "dangling.pt")
    del payload["memory"]["prototypes"]
    atomic_save(payload, tmp_path / "missing.pt")
    for name in ("trunc", "junk", "foreign", "future", "dangling", "missing"):
        with pytest.raises(MemoryFileError):
            RBCIL.load(tmp_path / f"{name}.pt")
    eb = EBCIL(2, n_states=N_STATES)
    eb.observe(demo("A0", 30, _g()), "A")
    eb.save(tmp_path / "eb.pt")
    with pytest.raises(MemoryFileError, match="EBCIL"):
        RBCIL.load(tmp_path / "eb.pt")
    eb2 = EBCIL.load(tmp_path / "eb.pt")
    assert eb2.memory.concept_labels == {0: "A"}


# --------------------------------------------------------------------------- batch baselines (Sec. V-A3)
def test_batch_baselines(stream):
    xs, ys, vs = [x for x, _, _ in stream], [c for _, c, _ in stream], [v for _, _, v in stream]
    test = make_stream(50, n=2)
    for cls, n_models in ((BatchConceptual, 3), (BatchPerceptual, 4), (BatchBoth, 7)):
        b = cls(2, n_states=N_STATES).fit(xs, ys, vs)
        assert len(b.models) == n_models
        r = b.recognize(test[0][0])  # the learners' result type: eqs. 2-3 written once
        assert isinstance(r, Recognition) and isinstance(r.model, ModelRef) and r.concept == test[0][1]
        assert r.score == max(r.log_likelihoods.values()) == r.scores[r.concept]
        pred = b.predict([x for x, _, _ in test])
        assert sum(p == c for p, (_, c, _) in zip(pred, test)) / len(test) >= 0.9
    assert BatchPerceptual(2, n_states=N_STATES).fit(xs, ys, vs).regenerate("B", "B1", length=20).shape == (20, 2)
    with pytest.raises(ValueError, match="no perceptual model"):
        BatchConceptual(2, n_states=N_STATES).fit(xs, ys).regenerate("B")
    with pytest.raises(ValueError, match="variant label"):
        BatchPerceptual(2, n_states=N_STATES).fit(xs, ys)
    with pytest.raises(ValueError, match="labels"):
        BatchConceptual(2).fit(xs, ys[:-1])


def test_alternative_options_run_and_stay_pure(stream):
    short = stream[:16]
    learner, teacher = run_rbcil(short, seed=1, update_mode="retrain", distance_source="training",
                                 ll_min_mode="per_frame", conceptual_update="all")
    for p in learner.memory.ltm.perceptual():
        per_frame = [float(v) / s.shape[0] for v, s in zip(_ll(p.model, p.sequences), p.sequences)]
        assert p.ll_min == pytest.approx(min(per_frame))  # ll_min in per-frame units
    labels = {}
    for r, (_, c, _) in zip(learner.history, short):
        labels.setdefault(r.concept, set()).add(c)
    assert all(len(s) == 1 for s in labels.values())
    ex, _ = run_rbcil(short, seed=1, conceptual_prototypes=False, untried_order="exemplars")
    cr, _ = run_rbcil(short, seed=1, conceptual_prototypes=False)
    # ranking prototype-less concepts by their exemplars needs no more tries than creation order
    assert sum(r.n_tries for r in ex.history) <= sum(r.n_tries for r in cr.history)
    assert any(ref.kind == "exemplar" for ref in ex._score(short[-1][0]))


def test_plot_gesture_saves_png(tmp_path):
    out = plot_gesture(demo("A0", 30, _g()), str(tmp_path / "g.png"), title="arc")
    assert (tmp_path / "g.png").stat().st_size > 500 and out.endswith("g.png")
    with pytest.raises(ValueError, match="trajectory"):
        plot_gesture(torch.zeros(5), str(tmp_path / "bad.png"))
