"""Loaders for real recording formats, each returning a `pdrjax.types.Recording` and its reference.

`pdrjax.io.streams` holds what they share: stream validation, the common clock, units, phase detection and
the shortest recording accepted (`pdrjax.io.streams.MIN_DURATION_S`). The text loaders read their files
through `pdrjax.io._text`, one policy for all: a malformed line is a ValueError naming the loader, the file
and the line; binary garbage lines and a last line cut short are dropped with a warning and listed in the
reference's ``dropped_lines``.
"""

from pdrjax.io.broad import BroadReference as BroadReference
from pdrjax.io.broad import load_broad as load_broad
from pdrjax.io.csv import PRESETS as PRESETS
from pdrjax.io.csv import XIO_FUSION_COLUMNS as XIO_FUSION_COLUMNS
from pdrjax.io.csv import XIO_FUSION_UNITS as XIO_FUSION_UNITS
from pdrjax.io.csv import CsvReference as CsvReference
from pdrjax.io.csv import load_csv as load_csv
from pdrjax.io.ipin import IpinReference as IpinReference
from pdrjax.io.ipin import load_ipin as load_ipin
from pdrjax.io.ipol import IpolReference as IpolReference
from pdrjax.io.ipol import load_ipol as load_ipol
from pdrjax.io.streams import Phases as Phases
from pdrjax.io.streams import StreamInfo as StreamInfo
from pdrjax.io.streams import build_recording as build_recording
from pdrjax.io.streams import detect_phases as detect_phases
from pdrjax.io.tyrex import TyrexAttitude as TyrexAttitude
from pdrjax.io.tyrex import TyrexMocap as TyrexMocap
from pdrjax.io.tyrex import TyrexReference as TyrexReference
from pdrjax.io.tyrex import calibrated_gyro as calibrated_gyro
from pdrjax.io.tyrex import load_tyrex as load_tyrex
from pdrjax.io.tyrex import load_tyrex_magnetometer as load_tyrex_magnetometer
from pdrjax.io.tyrex import tyrex_start_time as tyrex_start_time

__all__ = [
    "PRESETS",
    "XIO_FUSION_COLUMNS",
    "XIO_FUSION_UNITS",
    "BroadReference",
    "CsvReference",
    "IpinReference",
    "IpolReference",
    "Phases",
    "StreamInfo",
    "TyrexAttitude",
    "TyrexMocap",
    "TyrexReference",
    "build_recording",
    "calibrated_gyro",
    "detect_phases",
    "load_broad",
    "load_csv",
    "load_ipin",
    "load_ipol",
    "load_tyrex",
    "load_tyrex_magnetometer",
    "tyrex_start_time",
]
