"""numba's start without scipy.linalg (needle_ompl.jit), and warm's bytecode of imported modules."""

from __future__ import annotations

import importlib.util
import json
import marshal
import math
import os
import subprocess
import sys
import textwrap

import pytest

from needle_ompl.commands import warm_cmd

KERNEL_FIRST = textwrap.dedent("""
    import json, math, sys
    from needle_ompl import force
    n = force.proximal_force_scalar(2.0, 0.01, 30.0, 0.5, 1.5)
    from numba.np import arraymath
    seen = {"linalg": "scipy.linalg" in sys.modules, "blas": arraymath._HAVE_BLAS, "n": n}
    import numpy as np
    import scipy.linalg
    from scipy.linalg import cython_blas
    a, b = np.arange(6.0).reshape(2, 3), np.arange(12.0).reshape(3, 4)
    seen["same_module"] = cython_blas is sys.modules["scipy.linalg.cython_blas"]
    seen["dgemm"] = bool(np.array_equal(scipy.linalg.blas.dgemm(1.0, a, b), a @ b))
    print(json.dumps(seen))
""")


def test_a_kernel_runs_without_scipy_linalg_and_numba_still_finds_blas():
    r = subprocess.run([sys.executable, "-c", KERNEL_FIRST], capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr
    seen = json.loads(r.stdout.strip().splitlines()[-1])
    a = 0.5 * 0.01 * 30.0  # the closed form n = n_d e^a + mu f_c l expm1(a) / a
    assert seen["n"] == pytest.approx(2.0 * math.exp(a) + 0.5 * 1.5 * 30.0 * math.expm1(a) / a, rel=1e-12)
    assert seen["linalg"] is False  # numba's registries loaded, scipy.linalg's package not
    assert seen["blas"] is True  # numba's BLAS check found the table
    assert seen["same_module"] is True and seen["dgemm"] is True  # scipy.linalg imports around it


BLAS_KERNEL = textwrap.dedent("""
    import numpy as np
    from needle_ompl.jit import numba
    @numba.njit
    def product(a, b):
        return np.dot(a, b)
    a, b = np.arange(6.0).reshape(2, 3), np.arange(12.0).reshape(3, 4)
    import sys
    assert "scipy.linalg" not in sys.modules
    print(bool(np.array_equal(product(a, b), a @ b)))
""")


@pytest.mark.slow
def test_a_kernel_calling_blas_compiles_against_the_table_loaded_alone():
    r = subprocess.run([sys.executable, "-c", BLAS_KERNEL], capture_output=True, text=True, timeout=600)
    assert r.returncode == 0, r.stderr
    assert r.stdout.strip().splitlines()[-1] == "True"


def test_warm_writes_the_bytecode_of_imported_modules_without_any(tmp_path, monkeypatch):
    source = tmp_path / "warm_probe_module.py"
    source.write_text("VALUE = sum(range(10))\n")
    monkeypatch.syspath_prepend(str(tmp_path))
    monkeypatch.setattr(sys, "dont_write_bytecode", True)
    import warm_probe_module

    cached = importlib.util.cache_from_source(str(source))
    try:
        assert not os.path.exists(cached)
        assert warm_cmd._write_bytecode([warm_probe_module, math]) == 1  # math: built in, no source
        with open(cached, "rb") as f:
            code = marshal.loads(f.read()[16:])  # the header: magic, flags, mtime, size
        namespace: dict = {}
        exec(code, namespace)
        assert namespace["VALUE"] == 45
        assert warm_cmd._write_bytecode([warm_probe_module]) == 0  # up to date: nothing written again
    finally:
        sys.modules.pop("warm_probe_module", None)
