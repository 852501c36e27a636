"""qcar-id: identify a quarter-car model from test-rig records, estimate the
road input and tire force from two accelerometers, and report the result.

The package imports nothing heavy at top level; import the submodules
(``qcar_id.model``, ``qcar_id.records``, ...) for the library.
"""

#: The one source of the version: pyproject.toml reads it (setuptools dynamic version).
__version__ = "0.1.0"

__all__ = ["__version__"]
