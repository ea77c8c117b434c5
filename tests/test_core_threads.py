import multiprocessing as mp
import os
from concurrent.futures import ProcessPoolExecutor

from icenav.core.threads import THREAD_VARS, single_threaded_children


def _child_env() -> dict:
    return {k: os.environ.get(k) for k in THREAD_VARS}


def test_spawned_children_get_one_thread_and_the_parent_is_restored(monkeypatch):
    monkeypatch.setenv("OPENBLAS_NUM_THREADS", "7")
    monkeypatch.delenv("MKL_NUM_THREADS", raising=False)
    before = {k: os.environ.get(k) for k in THREAD_VARS}
    with single_threaded_children():
        with ProcessPoolExecutor(1, mp_context=mp.get_context("spawn")) as pool:
            child = pool.submit(_child_env).result()
    assert child == {k: "1" for k in THREAD_VARS}
    assert {k: os.environ.get(k) for k in THREAD_VARS} == before  # "7" back, MKL unset again


def test_environment_restored_after_an_error(monkeypatch):
    monkeypatch.delenv("OMP_NUM_THREADS", raising=False)
    try:
        with single_threaded_children():
            raise ValueError("boom")
    except ValueError:
        pass
    assert "OMP_NUM_THREADS" not in os.environ
