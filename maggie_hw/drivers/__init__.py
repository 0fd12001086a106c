"""CAN drivers, one per board, each a ``can.Listener`` on a bus the caller opened."""

from maggie_hw.drivers.battery import BatteryDriver
from maggie_hw.drivers.ir import IrDriver
from maggie_hw.drivers.mobile_base import MobileBaseDriver
from maggie_hw.drivers.monitor import BusMonitor
from maggie_hw.drivers.pc import PcHeartbeat

__all__ = ["BatteryDriver", "BusMonitor", "IrDriver", "MobileBaseDriver", "PcHeartbeat"]
