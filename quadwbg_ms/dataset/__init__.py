"""Rendered dataset export (``quadwbg export``) and its reader.

The on-disk layout, every dataset's shape and dtype, and what the grasp labels are (and are
not) are documented in :mod:`quadwbg_ms.dataset.schema`. Entry points: :class:`ExportConfig` +
:func:`run_export` (writing, resumable) and :class:`DatasetReader` (reading, sha256-verified).
"""

from quadwbg_ms.dataset.export import ExportConfig, run_export, validate_export_config
from quadwbg_ms.dataset.manifest import DatasetIntegrityError, sha256_file
from quadwbg_ms.dataset.reader import DatasetReader
from quadwbg_ms.dataset.schema import SCHEMA_VERSION
from quadwbg_ms.dataset.writer import ShardWriter

__all__ = ["DatasetIntegrityError", "DatasetReader", "ExportConfig", "SCHEMA_VERSION", "ShardWriter", "run_export",
           "sha256_file", "validate_export_config"]
