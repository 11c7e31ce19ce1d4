import os

import pytest

os.environ.setdefault("OMP_NUM_THREADS", "1")
os.environ.setdefault("HF_HUB_OFFLINE", "1")
os.environ.setdefault("TOKENIZERS_PARALLELISM", "false")
# the knowledge reasoner's embedding cache file is where the user's is ($AFFORDGRASP_CACHE_DIR, else
# ~/.cache/affordgrasp): it holds exactly the vectors the model computes for the shipped knowledge,
# so sharing it changes no result and spares every test session the ~50 s of embedding it

try:
    import torch

    torch.set_num_threads(1)
except ImportError:  # pragma: no cover
    pass


@pytest.fixture(autouse=True, scope="session")
def _knowledge_embeddings_once():
    """Embed each distinct batch of texts of the knowledge reasoner once per test session.

    Every ``KnowledgeReasoner`` embeds its whole knowledge base and part knowledge (a few hundred
    texts, about 2 s on one thread) the first time it reasons, and the command-line tests build one
    per command. The same texts through the same model (``model_path``, ``device``) give the same
    vectors, so the tests see exactly what they would see without this; a broken model path is
    never cached (its call raises) and still fails where it did.
    """
    try:
        from affordgrasp.reasoning.knowledge import KnowledgeReasoner
    except ImportError:  # pragma: no cover
        yield
        return
    original = KnowledgeReasoner._encode
    cache: dict[tuple, object] = {}

    def _encode(self, texts):
        key = (self.model_path, self.device, tuple(texts))
        if key not in cache:
            cache[key] = original(self, texts)
        return cache[key].copy()

    KnowledgeReasoner._encode = _encode
    yield
    KnowledgeReasoner._encode = original
