"""How the package's UFL forms are compiled: :func:`form` is ``dolfinx.fem.form`` with
the kernels built for this machine's processor.

FFCx writes each form's kernel as C; DOLFINx compiles it with ``-O2`` for a generic
x86-64 (or whatever the platform's default is).  The plate's kernels are long
straight-line arithmetic (the ANCF director, the condensed thickness parameters, their
derivatives), which the processor's own vector instructions speed up: measured on the
40x40 planar DEA (AMD EPYC, znver3), the tangent's matrix-free action 14.6 -> 10.8 ms,
the tangent matrix 93 -> 75 ms, the residual 5.3 -> 4.8 ms (``docs/performance.md``).
The results are bit-identical to the generic kernels' (checked on the planar DEA): FFCx
compiles as ISO C (``-std=c17``), where GCC contracts no multiply-add into a fused one,
and no flag here allows reassociation.

The target processor is resolved once, by asking the C compiler what ``-march=native``
means here (``gcc -march=native -Q --help=target``), and passed by name
(``-march=znver3``): the name is part of the compiled module's cache key, so a cache
directory shared by machines of different processors never hands one of them another's
kernels.

Environment variable ``DEA_JIT_MARCH``: unset (or ``native``) for this resolution;
``generic`` for DOLFINx's default flags (kernels portable to any machine of the
architecture); any other value is passed as ``-march=<value>``.
"""

from __future__ import annotations

import functools
import os
import re
import subprocess
import sysconfig

#: The flags besides -march (DOLFINx's defaults).
BASE_FLAGS = ("-O2", "-g0")


@functools.cache
def native_march() -> str | None:
    """The processor name the C compiler gives ``-march=native`` here (e.g. 'znver3'),
    or None if it cannot say (no compiler, another compiler's output)."""
    cc = (sysconfig.get_config_var("CC") or "cc").split()[0]
    try:
        out = subprocess.run([cc, "-march=native", "-Q", "--help=target"], capture_output=True,
                             text=True, timeout=30, check=False).stdout
    except (OSError, subprocess.SubprocessError):
        return None
    m = re.search(r"^\s*-march=\s+(\S+)\s*$", out, flags=re.MULTILINE)
    return m.group(1) if m and m.group(1) != "native" else None


@functools.cache
def options() -> dict:
    """The JIT options of every form of the package (``cffi_extra_compile_args``)."""
    want = os.environ.get("DEA_JIT_MARCH", "native").strip() or "native"
    if want == "generic":
        return {}
    march = native_march() if want == "native" else want
    if march is None:
        return {}
    return {"cffi_extra_compile_args": [*BASE_FLAGS, f"-march={march}"]}


def form(expr, **kwargs):
    """``dolfinx.fem.form(expr)`` compiled with :func:`options`."""
    import dolfinx.fem as fem

    return fem.form(expr, jit_options=options(), **kwargs)
