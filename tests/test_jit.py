"""The forms' compile flags (:mod:`physics.jit`): the processor named, never 'native'
(the name is the cache key's guard), and the environment variable's three meanings."""

import pytest

from dea_fenicsx.physics import jit


def _options(monkeypatch, value):
    if value is None:
        monkeypatch.delenv("DEA_JIT_MARCH", raising=False)
    else:
        monkeypatch.setenv("DEA_JIT_MARCH", value)
    return jit.options.__wrapped__()


def test_native_is_resolved_to_the_processor_name(monkeypatch):
    name = jit.native_march()
    if name is None:
        pytest.skip("the C compiler does not name -march=native here")
    assert name and name != "native" and " " not in name
    for value in (None, "native", ""):
        flags = _options(monkeypatch, value)["cffi_extra_compile_args"]
        assert flags == [*jit.BASE_FLAGS, f"-march={name}"]


def test_generic_and_explicit_targets(monkeypatch):
    assert _options(monkeypatch, "generic") == {}
    flags = _options(monkeypatch, "x86-64-v2")["cffi_extra_compile_args"]
    assert flags[-1] == "-march=x86-64-v2" and "-march=native" not in flags


def test_package_forms_use_the_options(monkeypatch):
    """jit.form hands the options to dolfinx.fem.form (and the form assembles)."""
    import dolfinx_solver  # noqa: F401  (must precede dolfinx)

    import dolfinx.fem as fem
    import ufl
    from dolfinx import mesh
    from mpi4py import MPI

    seen = []
    real = fem.form

    def spy(expr, **kw):
        seen.append(kw.get("jit_options"))
        return real(expr, **kw)

    monkeypatch.setattr(fem, "form", spy)
    msh = mesh.create_unit_square(MPI.COMM_SELF, 2, 2)
    x = ufl.SpatialCoordinate(msh)
    f = jit.form(x[0] * ufl.dx(domain=msh))
    assert seen == [jit.options()]
    assert fem.assemble_scalar(f) == pytest.approx(0.5, abs=1e-14)
