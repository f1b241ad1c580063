"""Paths of the repository the tests read (vendored data, configs, notebooks), never anything outside it."""

from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
DATA = ROOT / "data"
