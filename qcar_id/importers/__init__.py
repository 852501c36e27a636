"""Import rig files (text, MATLAB, TDMS, MDF, HDF5) into ``qcar-id.record/1`` records.

``import_record(sources, cmap)`` reads the files with :func:`read_source`,
applies a :class:`ChannelMap` (TOML via :func:`load_map`, command-line pairs
via :func:`apply_cli`) and returns the record with its provenance.  The
readers import their libraries (scipy.io, h5py, npTDMS, asammdf) when called.
"""

from .build import ImportResult, import_record
from .chmap import ChannelMap, ChannelSpec, TimeSpec, apply_cli, load_map
from .sources import describe_foreign, read_source, sniff
from .table import Column, SourceTable

__all__ = ["ChannelMap", "ChannelSpec", "Column", "ImportResult", "SourceTable", "TimeSpec",
           "apply_cli", "describe_foreign", "import_record", "load_map", "read_source", "sniff"]
