"""Start-up imports (issue 24 item 17): no qcar_id module pulls scipy.signal at import.

``import scipy.signal`` costs 1-2.7 s of CPU with scipy 1.17 (it imports scipy.stats), so
the library and the CLI import it, and the other heavy scipy subpackages, only inside the
functions that use them.  Each check runs in a fresh interpreter: this process has long
since imported scipy.signal itself.
"""

from __future__ import annotations

import json
import os
import pkgutil
import subprocess
import sys
from pathlib import Path

import pytest

import qcar_id

ROOT = Path(__file__).resolve().parents[1]

# Heavy scipy subpackages no module may import at its top level (scipy.signal brings
# scipy.stats; scipy.interpolate and scipy.ndimage come along with either).
HEAVY = ("scipy.signal", "scipy.stats", "scipy.interpolate", "scipy.ndimage")

# The command modules whose runs the issue names, and the library modules they call.
COMMANDS = {
    "evaluate": ["qcar_id.commands.evaluate", "qcar_id.evaluation", "qcar_id.estimator"],
    "validate": ["qcar_id.commands.validate", "qcar_id.fit.validate"],
    "frf": ["qcar_id.commands.frf", "qcar_id.frf"],
    "simulate": ["qcar_id.commands.simulate", "qcar_id.simulate", "qcar_id.excitation"],
    "fit": ["qcar_id.commands.fit", "qcar_id.fit"],
    "info": ["qcar_id.commands.info"],
}

_PROBE = """
import importlib, json, sys
out = {}
for m in sys.argv[2:]:
    importlib.import_module(m)
    out[m] = [k for k in json.loads(sys.argv[1]) if k in sys.modules]
print(json.dumps(out))
"""


def _loaded_after(modules: list[str]) -> dict[str, list[str]]:
    """For each module, imported in order in a fresh interpreter: the HEAVY ones then loaded."""
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    r = subprocess.run([sys.executable, "-c", _PROBE, json.dumps(HEAVY), *modules],
                       capture_output=True, text=True, env=env, cwd=ROOT, timeout=300)
    assert r.returncode == 0, r.stderr
    return json.loads(r.stdout.strip().splitlines()[-1])


@pytest.mark.parametrize("command", sorted(COMMANDS))
def test_command_modules_do_not_import_scipy_signal(command):
    """The CLI, the command's module and its library modules leave scipy.signal unloaded."""
    modules = ["qcar_id.cli", *COMMANDS[command]]
    loaded = _loaded_after(modules)
    assert {m: v for m, v in loaded.items() if v} == {}, (
        f"`qcar-id {command}` imports a heavy scipy subpackage before its work starts: "
        "import it inside the function that needs it")


def test_no_qcar_id_module_imports_scipy_signal_at_top_level():
    """Every module of the package, all imported together, leaves scipy.signal unloaded."""
    modules = sorted(m.name for m in pkgutil.walk_packages(qcar_id.__path__, "qcar_id."))
    assert len(modules) > 50  # the walk found the package, not an empty path
    loaded = _loaded_after(modules)
    first = next(((m, v) for m, v in loaded.items() if v), None)
    assert first is None, f"importing {first[0]} loads {first[1]}: import it inside a function"


def test_probe_sees_a_scipy_signal_import():
    """The probe itself reports scipy.signal when a module does import it (it can fail)."""
    loaded = _loaded_after(["scipy.signal"])
    assert "scipy.signal" in loaded["scipy.signal"] and "scipy.stats" in loaded["scipy.signal"]
