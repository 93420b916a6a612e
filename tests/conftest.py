"""Shared fixtures."""

import os

import pytest
import torch


@pytest.fixture(scope="session", autouse=True)
def private_cache(tmp_path_factory):
    """The project's per-machine cache (data.decode_check's) goes to a folder of this test session
    (subprocesses inherit WAM_CACHE_DIR), not to ~/.cache/wam. XDG_CACHE_HOME stays as it is: other
    libraries keep their caches there (torch's compiled extensions, DeepSpeed's ops)."""
    old = os.environ.get("WAM_CACHE_DIR")
    os.environ["WAM_CACHE_DIR"] = str(tmp_path_factory.mktemp("wam_cache"))
    yield
    if old is None:
        os.environ.pop("WAM_CACHE_DIR", None)
    else:
        os.environ["WAM_CACHE_DIR"] = old


@pytest.fixture
def one_thread():
    """Tiny models on the shared 2-core machine train several times faster on one thread."""
    n = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(n)
