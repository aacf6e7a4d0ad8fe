"""Shared test fixtures."""

from __future__ import annotations

import json
import os
from pathlib import Path

import pytest

# --- photometry corpus (shared/photometry beside the repo clone; override: USDGONIO_PHOTOMETRY)

from helpers import CORPUS_SKIP_REASON, photometry_corpus_root  # noqa: E402


def _load_manifest() -> dict | None:
    path = photometry_corpus_root() / "manifest.json"
    return json.loads(path.read_text(encoding="utf-8")) if path.is_file() else None


@pytest.fixture(scope="session")
def corpus_dir() -> Path:
    """The corpus directory; skips the test when it is absent."""
    root = photometry_corpus_root()
    if not (root / "manifest.json").is_file():
        pytest.skip(CORPUS_SKIP_REASON.format(root=root))
    return root


@pytest.fixture(scope="session")
def manifest(corpus_dir: Path) -> dict:
    """The corpus manifest.json (``files``: one entry per file, ``file`` relative to the corpus)."""
    return json.loads((corpus_dir / "manifest.json").read_text(encoding="utf-8"))


_MANIFEST = _load_manifest()
_LDT_ENTRIES = [e for e in (_MANIFEST or {}).get("files", []) if e.get("format") == "LDT"]


@pytest.fixture(params=_LDT_ENTRIES or [None],
                ids=[Path(e["file"]).name for e in _LDT_ENTRIES] or ["no-corpus"])
def ldt_entry(request, corpus_dir: Path) -> dict:
    """Each EULUMDAT manifest entry in turn, with ``"path"`` set to the file's absolute path."""
    return {**request.param, "path": corpus_dir / request.param["file"]}


# --- IES LM-63 corpus entries and hand-written IES fixtures

_IES_ENTRIES = [e for e in (_MANIFEST or {}).get("files", []) if e.get("format") == "IES"]


@pytest.fixture(params=_IES_ENTRIES or [None],
                ids=[Path(e["file"]).name for e in _IES_ENTRIES] or ["no-corpus"])
def ies_entry(request, corpus_dir: Path) -> dict:
    """Each IES manifest entry in turn, with ``"path"`` set to the file's absolute path."""
    return {**request.param, "path": corpus_dir / request.param["file"]}


@pytest.fixture(scope="session")
def ies_fixtures() -> Path:
    """Directory of the small hand-written IES files (tests/fixtures/ies)."""
    return Path(__file__).resolve().parent / "fixtures" / "ies"


@pytest.fixture(autouse=True, scope="session")
def _model_cache_dir(tmp_path_factory):
    """Solves in the tests keep their tabulated models in a session folder, not ~/.cache."""
    previous = os.environ.get("USDGONIO_CACHE_DIR")
    os.environ["USDGONIO_CACHE_DIR"] = str(tmp_path_factory.mktemp("model_cache"))
    yield
    if previous is None:
        os.environ.pop("USDGONIO_CACHE_DIR", None)
    else:
        os.environ["USDGONIO_CACHE_DIR"] = previous
