"""The knowledge reasoner's embedding cache file (``embedding_cache``, ``cache_dir``): a later process
loads the knowledge's embeddings instead of computing them, and gets the same vectors. A fake encoder
stands in for the model, so these tests need no weights."""

from __future__ import annotations

import numpy as np
import pytest

from affordgrasp.reasoning.knowledge import KnowledgeReasoner


def _fake_model(tmp_path):
    model = tmp_path / "model"
    model.mkdir()
    (model / "weights.bin").write_bytes(b"x" * 10)
    return model


@pytest.fixture
def counted(monkeypatch):
    """Replace the model by a deterministic fake; returns the list of batch sizes it was asked for."""
    calls: list[int] = []

    def encode(self, texts):
        calls.append(len(texts))
        rows = [np.random.default_rng(abs(hash(t)) % 2**32).standard_normal(8) for t in texts]
        emb = np.asarray(rows, dtype=np.float32).reshape(len(texts), 8)
        return emb / np.linalg.norm(emb, axis=1, keepdims=True)

    monkeypatch.setattr(KnowledgeReasoner, "_encode", encode)
    return calls


def _kb_vectors(r: KnowledgeReasoner) -> np.ndarray:
    r._ensure_kb_embeddings()
    return np.concatenate([r._name_emb, r._kind_emb, *r._use_emb.values()])


def test_second_reasoner_loads_the_same_vectors(tmp_path, counted):
    model, cache = _fake_model(tmp_path), tmp_path / "cache"
    first = _kb_vectors(KnowledgeReasoner(model_path=str(model), cache_dir=str(cache)))
    assert len(counted) == 1 and counted[0] > 1000
    files = list(cache.glob("knowledge-*.npy"))
    assert len(files) == 1 and not list(cache.glob("*.tmp"))
    second = _kb_vectors(KnowledgeReasoner(model_path=str(model), cache_dir=str(cache)))
    assert len(counted) == 1  # loaded, not embedded again
    np.testing.assert_array_equal(first, second)


def test_another_model_or_other_texts_get_another_file(tmp_path, counted):
    model, cache = _fake_model(tmp_path), tmp_path / "cache"
    _kb_vectors(KnowledgeReasoner(model_path=str(model), cache_dir=str(cache)))
    (model / "weights.bin").write_bytes(b"y" * 11)  # a different model file
    _kb_vectors(KnowledgeReasoner(model_path=str(model), cache_dir=str(cache)))
    r = KnowledgeReasoner(model_path=str(model), cache_dir=str(cache))
    texts = ["drink water", "cut paper"]
    assert r._cache_file(texts) != r._cache_file(texts[::-1])
    assert len(counted) == 2 and len(list(cache.glob("knowledge-*.npy"))) == 2


def test_a_damaged_file_is_embedded_again(tmp_path, counted):
    model, cache = _fake_model(tmp_path), tmp_path / "cache"
    first = _kb_vectors(KnowledgeReasoner(model_path=str(model), cache_dir=str(cache)))
    (path,) = cache.glob("knowledge-*.npy")
    path.write_bytes(b"not an array")
    again = _kb_vectors(KnowledgeReasoner(model_path=str(model), cache_dir=str(cache)))
    assert len(counted) == 2
    np.testing.assert_array_equal(first, again)
    np.testing.assert_array_equal(np.load(path), np.load(path))  # rewritten, readable
    np.save(path, np.zeros((3, 8), dtype=np.float32))  # readable, but of another batch
    _kb_vectors(KnowledgeReasoner(model_path=str(model), cache_dir=str(cache)))
    assert len(counted) == 3


def test_off_or_unwritable(tmp_path, counted):
    model = _fake_model(tmp_path)
    _kb_vectors(KnowledgeReasoner(model_path=str(model), cache_dir=str(tmp_path / "c"), embedding_cache=False))
    assert not (tmp_path / "c").exists()
    blocked = tmp_path / "file"
    blocked.write_text("a file where the folder should be")
    vecs = _kb_vectors(KnowledgeReasoner(model_path=str(model), cache_dir=str(blocked / "sub")))
    assert vecs.shape[1] == 8 and len(counted) == 2


def test_default_folder_follows_the_environment(tmp_path, monkeypatch, counted):
    model = _fake_model(tmp_path)
    monkeypatch.setenv("AFFORDGRASP_CACHE_DIR", str(tmp_path / "env"))
    _kb_vectors(KnowledgeReasoner(model_path=str(model)))
    assert len(list((tmp_path / "env").glob("knowledge-*.npy"))) == 1


def test_old_cache_files_are_pruned(tmp_path, counted):
    """Writing a new file keeps the most recently used ones (``_CACHE_KEEP``) and leaves other files."""
    import os

    from affordgrasp.reasoning.knowledge import _CACHE_KEEP

    model, cache = _fake_model(tmp_path), tmp_path / "cache"
    cache.mkdir()
    old = [cache / f"knowledge-old{i}.npy" for i in range(_CACHE_KEEP + 2)]
    for i, f in enumerate(old):
        np.save(f, np.zeros((1, 8), dtype=np.float32))
        os.utime(f, (1_000_000 + i, 1_000_000 + i))
    (cache / "notes.txt").write_text("not ours")
    _kb_vectors(KnowledgeReasoner(model_path=str(model), cache_dir=str(cache)))
    kept = {f.name for f in cache.glob("knowledge-*.npy")}
    assert len(kept) == _CACHE_KEEP and (cache / "notes.txt").exists()
    assert {f.name for f in old[-(_CACHE_KEEP - 1):]} <= kept  # the newest old ones and the new file
    assert old[0].name not in kept


def test_object_uses_are_embedded_when_a_candidate_needs_them(tmp_path, counted):
    """The first batch holds the categories' uses and the names; an everyday object's own uses are
    embedded on the first call that has it as a candidate, once per process."""
    r = KnowledgeReasoner(model_path=str(_fake_model(tmp_path)), cache_dir=str(tmp_path / "cache"))
    r._ensure_kb_embeddings()
    assert len(counted) == 1
    # an object that lends its own uses to itself under the fake vectors (a one-word name: no head noun)
    name = next(n for n in sorted(r._uses_of) if " " not in n and r.lending_objects(n) == [n])
    uses = r._uses_of[name][1]
    assert not any(u in r._text_emb for u in uses)
    r.reason("the plants are dry", candidates=[name, "mug"])
    assert all(u in r._text_emb for u in uses)
    n = len(counted)
    r.reason("the plants are dry", candidates=[name, "mug"])
    assert len(counted) == n + 1  # only the instruction is embedded again
