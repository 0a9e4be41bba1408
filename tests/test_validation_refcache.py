"""Reference cache (keyed by content, re-render only on change) and the half-sample noise estimate."""
import numpy as np
import pytest

from mi_shellnoise.camera import Camera
from mi_shellnoise.model.gaussian import GaussianSet
from validation import refcache
from validation.cases import Case

TRUTH = np.linspace(0, 1, 24 * 20 * 3).reshape(20, 24, 3)
SIGMA = 0.2                       # per-sample standard deviation of the fake renderer


class FakeRenderer:
    """Mean of spp samples TRUTH + N(0, SIGMA^2), independent across seeds."""

    name = "fake"

    def __init__(self):
        self.calls = []

    def version(self):
        return "1"

    def render(self, case, spp, seed):
        self.calls.append((spp, seed))
        rng = np.random.default_rng(seed + 1000 * len(case.background))
        return TRUTH + rng.normal(0, SIGMA / np.sqrt(spp), TRUTH.shape)


def _case(mass=0.1, bg=(0.0, 0.0, 0.0)):
    gs = GaussianSet(np.zeros((1, 3)), np.eye(3)[None], np.full((1, 3), 0.2), [mass], np.ones((1, 3)))
    return Case("blob", "far", Camera(resolution=(24, 20)), bg, lambda: gs)


def test_noise_estimate_of_independent_halves():
    rng = np.random.default_rng(0)
    for spp in (2, 8, 32):
        a = TRUTH + rng.normal(0, SIGMA / np.sqrt(spp / 2), TRUTH.shape)
        b = TRUTH + rng.normal(0, SIGMA / np.sqrt(spp / 2), TRUTH.shape)
        est = refcache.noise_estimate(a, b)
        true = np.sqrt(np.mean((0.5 * (a + b) - TRUTH) ** 2))
        assert est == pytest.approx(SIGMA / np.sqrt(spp), rel=0.05)
        assert est == pytest.approx(true, rel=0.08)
    assert refcache.noise_estimate(TRUTH, TRUTH) == 0.0


def test_cache_renders_once_and_reuses(tmp_path):
    cache, fake, case = refcache.RefCache(tmp_path), FakeRenderer(), _case()
    r1 = cache.get(case, fake, 16)
    assert r1.spp == 16 and not r1.cached and len(fake.calls) == 2
    assert r1.noise_rmse == pytest.approx(SIGMA / 4, rel=0.1)
    r2 = cache.get(case, fake, 16)                 # same content: from disk, nothing rendered
    assert r2.cached and len(fake.calls) == 2
    assert np.array_equal(r2.a, r1.a) and r2.key == r1.key
    r3 = cache.get(case, fake, 8)                  # fewer samples asked: still the cached 16
    assert r3.spp == 16 and len(fake.calls) == 2
    r4 = cache.get(case, fake, 32)                 # more: only the missing samples are rendered
    assert r4.spp == 32 and len(fake.calls) == 4 and fake.calls[-1][0] == 8


def test_an_interrupted_save_leaves_the_entry_as_it_was(tmp_path, monkeypatch):
    """The halves and the meta of an entry always agree: a run stopped after writing the new
    halves but before the meta reads back the old entry (its halves, its sample count)."""
    cache, fake, case = refcache.RefCache(tmp_path), FakeRenderer(), _case()
    r16 = cache.get(case, fake, 16)

    def stop(*a, **k):
        raise KeyboardInterrupt
    monkeypatch.setattr(refcache.files, "write_text", stop)
    with pytest.raises(KeyboardInterrupt):
        cache.get(case, fake, 32)                  # renders 16 more, dies writing the meta
    monkeypatch.undo()
    back = cache.load(r16.key)
    assert back.spp == 16 and np.array_equal(back.a, r16.a) and np.array_equal(back.b, r16.b)
    r32 = cache.get(case, fake, 32)                # the next run completes it
    assert r32.spp == 32 and not np.array_equal(r32.a, r16.a)
    left = sorted(f.name for f in (tmp_path / r16.key).iterdir())
    assert left == ["a-32.exr", "b-32.exr", "meta.json"]    # the old halves are gone


def test_cache_key_follows_scene_model_and_renderer(tmp_path, monkeypatch):
    cache, fake = refcache.RefCache(tmp_path), FakeRenderer()
    k = cache.key(_case(), fake)
    assert cache.key(_case(), fake) == k
    assert cache.key(_case(mass=0.2), fake) != k                 # the scene's Gaussians
    assert cache.key(_case(bg=(0.0, 0.0, 0.1)), fake) != k       # background
    c = _case()
    c.camera = Camera(origin=(0, 0, 4), resolution=(24, 20))
    assert cache.key(c, fake) != k                               # view
    fake.version = lambda: "2"
    assert cache.key(_case(), fake) != k                         # renderer version
    fake.version = lambda: "1"
    monkeypatch.setattr(refcache, "model_version", lambda: "another model")
    assert cache.key(_case(), fake) != k                         # model version
    assert len(refcache.model_version.__call__()) > 0


def test_refine_reaches_target_noise(tmp_path):
    cache, fake, case = refcache.RefCache(tmp_path), FakeRenderer(), _case()
    ref = cache.get(case, fake, 4)
    target = ref.noise_rmse / 5
    ref = cache.refine(case, fake, ref, target, max_spp=4096)
    assert ref.noise_rmse <= target and ref.meta["converged"]
    assert ref.spp >= 4 * 25 * 0.8
    truth_err = np.sqrt(np.mean((ref.image - TRUTH) ** 2))
    assert truth_err == pytest.approx(ref.noise_rmse, rel=0.15)
    seeds = [s for _, s in fake.calls]
    assert len(set(seeds)) == len(seeds)                         # every batch independent
    again = cache.get(case, fake, 4)
    assert again.cached and again.spp == ref.spp and again.meta["converged"]


def test_large_renders_are_split_into_calls_with_own_seeds(tmp_path, monkeypatch):
    monkeypatch.setattr(refcache, "MAX_SAMPLES_PER_CALL", 24 * 20 * 3)     # 3 spp per call
    cache, fake, case = refcache.RefCache(tmp_path), FakeRenderer(), _case()
    ref = cache.get(case, fake, 16)
    assert ref.spp == 16 and [n for n, _ in fake.calls] == [3, 3, 2, 3, 3, 2]
    assert len({s for _, s in fake.calls}) == 6
    assert ref.noise_rmse == pytest.approx(SIGMA / 4, rel=0.1)


def test_refine_respects_caps(tmp_path):
    cache, fake, case = refcache.RefCache(tmp_path), FakeRenderer(), _case()
    ref = cache.get(case, fake, 4)
    ref = cache.refine(case, fake, ref, 1e-9, max_spp=64)
    assert ref.spp == 64 and ref.meta["converged"] is False


def test_case_hash_from_real_scene():
    from validation.methods import OracleMethod
    case = _case()
    img = OracleMethod().render(case, 1, 0)
    assert img.shape == (20, 24, 3) and np.all(np.isfinite(img))
    assert refcache.case_hash(case) == refcache.case_hash(_case())
