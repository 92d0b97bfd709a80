"""Test set-up: the LLVM choice must precede the first import of drjit."""

from mitvol.llvm import select_libllvm

select_libllvm()

import mitsuba as mi  # noqa: E402
import pytest  # noqa: E402

mi.set_variant("llvm_ad_rgb")

import mitvol  # noqa: E402,F401  (registers the plugins)


@pytest.fixture
def kernel_history():
    """Collects the kernels launched inside the ``with`` block of a test."""
    import contextlib

    import drjit as dr

    @contextlib.contextmanager
    def record():
        dr.kernel_history()   # clear
        kernels = []
        with dr.scoped_set_flag(dr.JitFlag.KernelHistory, True):
            yield kernels
            kernels.extend(dr.kernel_history())
    return record


def new_kernels(kernels):
    """The JIT kernels of a kernel history that the process did not already hold:
    compiled, or loaded from Dr.Jit's disk cache (which marks them ``cache_hit`` and
    ``cache_disk``: a kernel a parameter change should not need, whoever compiled it)."""
    import drjit as dr
    return [k for k in kernels if k["type"] == dr.KernelType.JIT and (not k["cache_hit"] or k["cache_disk"])]


def traces_of(monkeypatch, module, name) -> list:
    """A list that grows by one each time ``module.name`` (a function the march calls
    while Dr.Jit traces it) is called: how often a render traced its loop body."""
    calls = []
    original = getattr(module, name)

    def counted(*args, **kwargs):
        calls.append(1)
        return original(*args, **kwargs)

    monkeypatch.setattr(module, name, counted)
    return calls


class FakeTerminal:
    """A stderr that says it is a terminal and keeps what is written to it (tqdm bars
    show only on terminals)."""

    def __init__(self):
        self.written = []

    @property
    def text(self) -> str:
        return "".join(self.written)

    def isatty(self):
        return True

    def write(self, s):
        self.written.append(s)

    def flush(self):
        pass


def fake_terminal(monkeypatch) -> FakeTerminal:
    """stderr replaced by a :class:`FakeTerminal` for the rest of the test. Called in
    the test's body: pytest's output capture sets stderr again after the fixtures."""
    import sys
    fake = FakeTerminal()
    monkeypatch.setattr(sys, "stderr", fake)
    return fake


@pytest.fixture(scope="module")
def client():
    """A Dask client on a ``distributed.LocalCluster`` of two worker processes, one thread
    each, one per test module (the Dask tests'; Dask is imported only where it is used)."""
    import distributed

    # Work stealing on, Dask's default: a sort-last brick task stolen by another worker
    # launches the march kernel that worker already traced (one for every brick: the
    # grid's placement is opaque), so the kernel counts the tests check hold either way
    cluster = distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True,
                                       dashboard_address=None, silence_logs=40)
    c = distributed.Client(cluster)
    yield c
    c.close()
    cluster.close()


@pytest.fixture(scope="module")
def chromium():
    """Debian's Chromium driven by Playwright, headless, one per test module."""
    from playwright.sync_api import sync_playwright

    from viewer_tools import launch_chromium
    with sync_playwright() as p:
        browser = launch_chromium(p)
        yield browser
        browser.close()
