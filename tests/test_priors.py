"""The priors store: format, Dirichlet predictive, labelled / posterior updates, idempotency, refusal of bad files."""
from __future__ import annotations

import json
from datetime import datetime, timezone
from pathlib import Path

import pytest
from hypothesis import given, settings, HealthCheck, strategies as st

from bayes import priors as P
from bayes.priors import PriorStore, ScanEntry, update_priors
from perception.errors import ParameterError, PriorStoreError, WreathError

OBJECTS = ("cube", "box", "prism", "cylinder", "sphere")
FACES = ("square", "rectangle", "rhombus", "rhomboid", "quadrilateral", "circle")


def _hash(i: int) -> str:
    return f"{i:064x}"


def _entry(i, n_objects=1, label=None, obj_post=None, face_posts=None):
    obj_post = {"cube": 0.7, "box": 0.2, "prism": 0.1} if obj_post is None else obj_post
    face_posts = face_posts if face_posts is not None else [{"square": 0.6, "rectangle": 0.4}]
    return ScanEntry(content_hash=_hash(i), path=f"scan{i}.png",
                     objects=tuple(dict(obj_post) for _ in range(n_objects)),
                     faces=tuple(dict(f) for f in face_posts), label=label)


@pytest.fixture
def store_path(tmp_path):
    return tmp_path / "priors.json"


# ----------------------------------------------------------------------------- defaults
def test_default_store_loads_with_the_contract_concepts():
    store = PriorStore.load()
    assert store.concepts("object") == OBJECTS
    assert store.concepts("face") == FACES
    assert Path(P.DEFAULT_PRIORS) == P.REPO_PRIORS  # running from the source tree


def test_default_concepts_match_the_concept_library():
    from concepts.library import FACE_CONCEPTS, OBJECT_CONCEPTS
    store = PriorStore.load(P.REPO_PRIORS)
    assert set(store.concepts("object")) == set(OBJECT_CONCEPTS)
    assert set(store.concepts("face")) == set(FACE_CONCEPTS)


def test_packaged_copy_is_in_sync_with_the_repo_store():
    repo, pkg = PriorStore.load(P.REPO_PRIORS), PriorStore.load(P.PACKAGED_PRIORS)
    for level in P.LEVELS:
        assert repo.alpha(level) == pkg.alpha(level)          # same pseudo-counts, same order
        assert set(pkg.counts(level).values()) == {0.0}       # the shipped copy is pristine
    assert pkg.scans == {} and pkg.history == []
    # byte-for-byte what the writer produces from the defaults
    assert P.PACKAGED_PRIORS.read_text() == P._dumps(P.default_document())


def test_pseudo_counts_are_modest_and_positive():
    store = PriorStore.load()
    for level in P.LEVELS:
        a = store.alpha(level)
        assert all(v > 0 for v in a.values())
        assert 5 <= sum(a.values()) <= 20
        assert min(store.predictive(level).values()) >= 0.05


def test_predictive_is_the_dirichlet_posterior_predictive(store_path):
    update_priors(store_path, [_entry(1, n_objects=3, label="prism")])
    store = PriorStore.load(store_path)
    a, n = store.alpha("object"), store.counts("object")
    total = sum(a.values()) + sum(n.values())
    pred = store.predictive("object")
    for c in OBJECTS:
        assert pred[c] == pytest.approx((a[c] + n[c]) / total, rel=1e-12)
    assert sum(pred.values()) == pytest.approx(1.0, abs=1e-12)
    assert pred["prism"] == pytest.approx((1.0 + 3) / (10 + 3))


def test_unknown_level_is_a_parameter_error():
    with pytest.raises(ParameterError, match="level"):
        PriorStore.load().predictive("scene")


# ----------------------------------------------------------------------------- updates
def test_labelled_update_adds_exactly_one_count_per_object(store_path):
    before = PriorStore.default()
    rep = update_priors(store_path, [_entry(1, n_objects=1)], label="cube")
    after = PriorStore.load(store_path)
    assert rep.created and len(rep.added) == 1 and not rep.skipped
    assert after.counts("object")["cube"] == before.counts("object")["cube"] + 1.0
    assert sum(after.counts("object").values()) == 1.0
    # two objects labelled -> exactly two more
    update_priors(store_path, [_entry(2, n_objects=2)], label="cube")
    assert PriorStore.load(store_path).counts("object") == {
        "cube": 3.0, "box": 0.0, "prism": 0.0, "cylinder": 0.0, "sphere": 0.0}


def test_faces_of_a_labelled_scan_are_counted_from_their_posteriors(store_path):
    faces = [{"square": 0.9, "rectangle": 0.1}, {"rectangle": 0.75, "quadrilateral": 0.25}]
    update_priors(store_path, [_entry(1, face_posts=faces)], label="box")
    c = PriorStore.load(store_path).counts("face")
    assert c["square"] == pytest.approx(0.9) and c["rectangle"] == pytest.approx(0.85)
    assert c["quadrilateral"] == pytest.approx(0.25)
    assert sum(c.values()) == pytest.approx(2.0)


def test_unlabelled_update_adds_posterior_weighted_counts(store_path):
    rep = update_priors(store_path, [_entry(1, obj_post={"cube": 0.6, "box": 0.3, "unknown": 0.1})])
    c = PriorStore.load(store_path).counts("object")
    assert c["cube"] == pytest.approx(0.6) and c["box"] == pytest.approx(0.3)
    assert sum(c.values()) == pytest.approx(0.9)   # mass on 'unknown' is not counted
    assert rep.added[0].objects == {"cube": 0.6, "box": 0.3}
    assert rep.added[0].label is None


def test_the_same_scan_twice_adds_nothing(store_path):
    update_priors(store_path, [_entry(7)], label="sphere")
    raw = store_path.read_bytes()
    rep = update_priors(store_path, [_entry(7)], label="sphere")
    assert rep.added == () and len(rep.skipped) == 1
    assert "already counted" in rep.skipped[0].reason
    assert store_path.read_bytes() == raw            # not even rewritten
    # a different label does not make it a new scan either
    rep = update_priors(store_path, [_entry(7)], label="cube")
    assert rep.added == () and store_path.read_bytes() == raw
    # nor does a duplicate inside one call count twice
    rep = update_priors(store_path, [_entry(8), _entry(8)], label="cube")
    assert len(rep.added) == 1 and len(rep.skipped) == 1
    assert PriorStore.load(store_path).counts("object")["cube"] == 1.0


def test_history_records_what_from_which_scan_when(store_path):
    t0 = datetime.now(timezone.utc).replace(microsecond=0)
    update_priors(store_path, [_entry(3)], label="cylinder")
    update_priors(store_path, [_entry(4)])
    store = PriorStore.load(store_path)
    assert [h["scan"] for h in store.history] == [_hash(3), _hash(4)]
    h = store.history[0]
    assert h["path"] == "scan3.png" and h["label"] == "cylinder" and h["mode"] == "label"
    assert h["added"]["object"] == {"cylinder": 1.0}
    assert h["time"].endswith("Z")
    when = datetime.fromisoformat(h["time"].replace("Z", "+00:00"))
    assert when.tzinfo is not None and when >= t0
    assert store.history[1]["mode"] == "posterior"
    assert set(store.scans) == {_hash(3), _hash(4)}


def test_missing_store_is_created_from_the_defaults(store_path):
    assert not store_path.exists()
    update_priors(store_path, [])
    store = PriorStore.load(store_path)
    assert store.alpha("object") == PriorStore.load(P.REPO_PRIORS).alpha("object")
    assert store.history == []


def test_missing_directory_is_refused(tmp_path):
    with pytest.raises(PriorStoreError, match="does not exist"):
        update_priors(tmp_path / "nope" / "p.json", [_entry(1)], label="cube")
    (tmp_path / "adir").mkdir()
    with pytest.raises(PriorStoreError, match="is a directory"):
        update_priors(tmp_path / "adir", [_entry(1)], label="cube")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["adir"]


def test_bad_label_and_bad_posteriors_leave_the_store_untouched(store_path):
    update_priors(store_path, [_entry(1)], label="box")
    raw = store_path.read_bytes()
    with pytest.raises(ParameterError, match="label"):
        update_priors(store_path, [_entry(2)], label="teapot")
    with pytest.raises(ParameterError, match="teapot"):
        update_priors(store_path, [_entry(2, obj_post={"teapot": 1.0})])
    with pytest.raises(ParameterError, match=r"\[0, 1\]"):
        update_priors(store_path, [_entry(2, obj_post={"cube": 1.5})])
    with pytest.raises(ParameterError, match="sum"):
        update_priors(store_path, [_entry(2, obj_post={"cube": 0.8, "box": 0.8})])
    with pytest.raises(ParameterError, match="content_hash"):
        update_priors(store_path, [{"content_hash": "not a hash", "objects": []}])
    # one bad entry among good ones: nothing is written
    with pytest.raises(ParameterError):
        update_priors(store_path, [_entry(5), _entry(6, face_posts=[{"hexagon": 1.0}])])
    assert store_path.read_bytes() == raw


# ----------------------------------------------------------------------------- refusal of bad files
_GOOD = json.loads(P.REPO_PRIORS.read_text())
_BAD_FILES = {
    "truncated": P.REPO_PRIORS.read_bytes()[:150],
    "empty": b"",
    "binary": bytes(range(256)),
    "foreign-json": json.dumps({"name": "some other tool", "levels": {}}).encode(),
    "json-list": b"[1, 2, 3]",
    "wrong-version": json.dumps({**_GOOD, "version": 2}).encode(),
    "no-levels": json.dumps({k: v for k, v in _GOOD.items() if k != "levels"}).encode(),
    "missing-level": json.dumps({**_GOOD, "levels": {"object": _GOOD["levels"]["object"]}}).encode(),
    "negative-alpha": json.dumps({**_GOOD, "levels": {**_GOOD["levels"], "object": {
        **_GOOD["levels"]["object"], "cube": {"alpha": -1.0, "count": 0.0}}}}).encode(),
    "string-count": json.dumps({**_GOOD, "levels": {**_GOOD["levels"], "face": {
        **_GOOD["levels"]["face"], "square": {"alpha": 1.0, "count": "3"}}}}).encode(),
    "unknown-concept": json.dumps({**_GOOD, "levels": {**_GOOD["levels"], "object": {
        **_GOOD["levels"]["object"], "teapot": {"alpha": 1.0, "count": 0.0}}}}).encode(),
    "missing-concept": json.dumps({**_GOOD, "levels": {**_GOOD["levels"], "object": {
        k: v for k, v in _GOOD["levels"]["object"].items() if k != "prism"}}}).encode(),
    "huge-alpha": json.dumps({**_GOOD, "levels": {**_GOOD["levels"], "object": {
        **_GOOD["levels"]["object"], "cube": {"alpha": 1e300, "count": 0.0}}}}).encode(),
    "nan-count": P.REPO_PRIORS.read_text().replace('"count": 0.0', '"count": NaN', 1).encode(),
}


@pytest.mark.parametrize("kind", sorted(_BAD_FILES))
def test_corrupt_or_foreign_store_is_refused_and_left_untouched(tmp_path, kind):
    path = tmp_path / "priors.json"
    path.write_bytes(_BAD_FILES[kind])
    with pytest.raises(PriorStoreError) as e:
        PriorStore.load(path)
    msg = str(e.value)
    assert str(path) in msg and "\n" not in msg
    with pytest.raises(PriorStoreError):
        update_priors(path, [_entry(1)], label="cube")
    assert path.read_bytes() == _BAD_FILES[kind]
    assert sorted(p.name for p in tmp_path.iterdir()) == ["priors.json", "priors.json.lock"]


def test_wrong_version_message_says_which_version():
    with pytest.raises(PriorStoreError, match="version 2"):
        PriorStore.from_bytes(_BAD_FILES["wrong-version"], source="x.json")
    with pytest.raises(PriorStoreError, match="not a Wreath priors store"):
        PriorStore.from_bytes(_BAD_FILES["foreign-json"], source="x.json")
    with pytest.raises(PriorStoreError, match="missing: prism"):
        PriorStore.from_bytes(_BAD_FILES["missing-concept"], source="x.json")
    with pytest.raises(PriorStoreError, match="unknown: 'teapot'"):
        PriorStore.from_bytes(_BAD_FILES["unknown-concept"], source="x.json")


def test_missing_or_directory_store_is_a_prior_store_error(tmp_path):
    with pytest.raises(PriorStoreError, match="no such file"):
        PriorStore.load(tmp_path / "absent.json")
    with pytest.raises(PriorStoreError, match="directory"):
        PriorStore.load(tmp_path)
    assert issubclass(PriorStoreError, WreathError)


# ----------------------------------------------------------------------------- properties
_post = st.dictionaries(st.sampled_from(OBJECTS), st.floats(0, 0.2), max_size=5)


@settings(max_examples=25, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(scans=st.lists(st.tuples(st.integers(0, 5), st.one_of(st.none(), st.sampled_from(OBJECTS)),
                                st.integers(0, 3), _post), min_size=1, max_size=6))
def test_counts_add_up_over_any_sequence_of_updates(tmp_path_factory, scans):
    path = tmp_path_factory.mktemp("prop") / "p.json"
    seen, expect = set(), {c: 0.0 for c in OBJECTS}
    for hid, label, n_obj, post in scans:
        update_priors(path, [_entry(hid, n_objects=n_obj, label=label, obj_post=post,
                                    face_posts=[])])
        if hid in seen or n_obj == 0:
            continue
        seen.add(hid)
        if label:
            expect[label] += n_obj
        else:
            for c, p in post.items():
                expect[c] += p * n_obj
    store = PriorStore.load(path)
    for c in OBJECTS:
        assert store.counts("object")[c] == pytest.approx(expect[c], abs=1e-5)
    assert sum(store.predictive("object").values()) == pytest.approx(1.0)
    assert len(store.history) == len(seen)


# ----------------------------------------------------------------------------- the engine uses the store
def test_repeated_evidence_moves_later_classifications(store_path):
    """Engine posteriors follow the store's predictive: posterior ratio = predictive ratio."""
    import numpy as np
    from bayes.engine import Engine
    row = {"sides_equal": (0.0005, 0.001), "angles_right": (6.0, 1.5),
           "diagonal_axes": (0.01, 0.01), "side_axes": (0.05, 0.01)}
    update_priors(store_path, [])
    before = PriorStore.load(store_path)
    p0 = Engine(priors=store_path).predict_proba([row])[0]
    o0 = Engine(priors=store_path).predict_proba([{"faces_congruent": (0.01, 0.01)}], "object")[0]
    update_priors(store_path, [ScanEntry(_hash(i), f"s{i}.png", objects=({"prism": 1.0},),
                                         faces=({"rhombus": 1.0},) * 3) for i in range(10)])
    after = PriorStore.load(store_path)
    engine = Engine(priors=after)
    p1 = engine.predict_proba([row])[0]
    o1 = engine.predict_proba([{"faces_congruent": (0.01, 0.01)}], "object")[0]
    classes = list(engine.classes_)
    k = classes.index("rhombus")
    assert after.predictive("face")["rhombus"] > before.predictive("face")["rhombus"] + 0.5
    assert p1[k] > p0[k] + 0.05                      # the face seen more often gains
    assert sum(p1) == pytest.approx(1.0) and sum(o1) == pytest.approx(1.0)
    j = list(engine.object_classes_).index("prism")
    assert o1[j] > o0[j] + 0.05                      # and so does the object
    # the object posterior follows the object predictive exactly (prior x likelihood)
    oc = list(engine.object_classes_)
    ratio = np.array([after.predictive("object")[c] / before.predictive("object")[c] for c in oc])
    want = o0 * ratio
    np.testing.assert_allclose(o1, want / want.sum(), rtol=1e-6, atol=1e-12)


# ----------------------------------------------------------------------------- the CLI
def _run(argv, capsys):
    from bayes.cli import main
    status = main(argv)
    out = capsys.readouterr()
    return status, out.out, out.err


@pytest.mark.parametrize("kind", ["truncated", "foreign-json", "wrong-version"])
def test_cli_refuses_a_bad_store_with_status_2_and_leaves_it(tmp_path, capsys, kind):
    path = tmp_path / "priors.json"
    path.write_bytes(_BAD_FILES[kind])
    status, out, err = _run(["update-priors", "no-such-scan.png", "--priors", str(path)], capsys)
    assert status == 2
    assert len(err.strip().splitlines()) == 1 and "Traceback" not in err and str(path) in err
    assert path.read_bytes() == _BAD_FILES[kind]


def test_cli_rejects_an_unknown_label(tmp_path, capsys):
    status, _, err = _run(["update-priors", "x.png", "--label", "teapot",
                           "--priors", str(tmp_path / "p.json")], capsys)
    assert status == 2 and "--label" in err and "cube" in err
    assert not (tmp_path / "p.json").exists()


@pytest.fixture(scope="module")
def synth_pngs(tmp_path_factory):
    from perception.io import save_depth_png
    from perception.synth import SynthObject, render_scene
    d = tmp_path_factory.mktemp("scans")
    paths = []
    for i, (kind, size) in enumerate([("cube", (0.2,)), ("box", (0.3, 0.2, 0.1))]):
        sc = render_scene([SynthObject(kind, size)], distance_m=1.0, seed=i)
        p = d / f"{kind}.png"
        save_depth_png(p, sc.depth_m, sc.intrinsics)
        paths.append(str(p))
    return paths


def test_cli_update_priors_counts_labelled_scans_once(tmp_path, capsys, synth_pngs):
    store = tmp_path / "p.json"
    status, out, err = _run(["update-priors", synth_pngs[0], "--label", "cube",
                             "--priors", str(store)], capsys)
    assert status == 0, err
    assert "created from the defaults" in out and "added" in out
    s1 = PriorStore.load(store)
    n_obj = s1.history[0]["added"]["object"].get("cube", 0.0)
    assert n_obj == s1.scans[s1.history[0]["scan"]]["objects"] >= 1
    assert s1.counts("object")["cube"] == n_obj and sum(s1.counts("object").values()) == n_obj
    raw = store.read_bytes()
    status, out, _ = _run(["update-priors", synth_pngs[0], "--label", "cube",
                           "--priors", str(store)], capsys)
    assert status == 0 and "already counted" in out
    assert store.read_bytes() == raw
    # unlabelled: posterior-weighted, fractional counts that sum to at most the objects found
    status, out, err = _run(["update-priors", synth_pngs[1], "--priors", str(store)], capsys)
    assert status == 0, err
    s2 = PriorStore.load(store)
    h = s2.history[-1]
    assert h["mode"] == "posterior" and h["path"] == synth_pngs[1]
    assert sum(h["added"]["object"].values()) <= s2.scans[h["scan"]]["objects"] + 1e-5  # 1e-6 rounding
    assert len(s2.history) == 2


@settings(max_examples=60, deadline=None)
@given(data=st.data())
def test_any_damaged_store_loads_or_raises_prior_store_error(data):
    """Truncations and byte flips anywhere never raise anything but PriorStoreError."""
    raw = bytearray(P.REPO_PRIORS.read_bytes())
    cut = data.draw(st.integers(0, len(raw)))
    flips = data.draw(st.lists(st.tuples(st.integers(0, len(raw) - 1), st.integers(0, 255)),
                               max_size=4))
    for i, b in flips:
        raw[i] = b
    damaged = bytes(raw[:cut])
    try:
        store = PriorStore.from_bytes(damaged, source="fuzz.json")
    except PriorStoreError as err:
        assert "\n" not in str(err)
    else:
        for level in P.LEVELS:
            assert sum(store.predictive(level).values()) == pytest.approx(1.0)


def test_entry_from_result_counts_unknown_objects_only_under_a_label(store_path):
    from types import SimpleNamespace as NS
    face = NS(probabilities={"square": 0.8, "rhombus": 0.2})
    res = NS(objects=(NS(concept="cube", probabilities={"cube": 0.9, "box": 0.1}, faces=(face,)),
                      NS(concept="unknown", probabilities={"cube": 0.5, "sphere": 0.5}, faces=())))
    entry = P.entry_from_result(res, _hash(1), "a.png")
    assert len(entry.objects) == 2 and len(entry.faces) == 1
    update_priors(store_path, [entry])
    c = PriorStore.load(store_path).counts("object")
    assert c["cube"] == pytest.approx(0.9) and c["sphere"] == 0.0
    update_priors(store_path, [P.entry_from_result(res, _hash(2), "b.png", label="cube")])
    assert PriorStore.load(store_path).counts("object")["cube"] == pytest.approx(2.9)
