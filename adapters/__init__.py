"""Where trials run: the contract, the simulated cell, the KEBA link, the IMU reader."""

from adapters.contract import Adapter, AdapterError, MotionParams, Recording
from adapters.loading import load_adapter

__all__ = ["Adapter", "AdapterError", "MotionParams", "Recording", "load_adapter"]
