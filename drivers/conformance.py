"""What a driver package hands the driver conformance suite (``tests/test_driver_conformance.py``).

Each driver package that has a simulator defines ``conformance_setup(shared_file, tmp_dir) ->
ConformanceRig``: its real simulator started on loopback, a driver connected to it through the
same sockets or transports it uses in production, and the two faults the suite needs (bad input,
silence).  ``shared_file(relative_path)`` returns a file of the shared data folder (the suite
passes ``conftest.shared_file``, which skips when the data is absent); ``tmp_dir`` is a fresh
folder for any file the rig must write.  The suite then runs the same checks on every driver,
as python-can's back-to-back tests do for its interfaces.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Callable

if TYPE_CHECKING:
    from simulators.joycon.hidsim import SimulatedHidDevice

    from .base import Driver

SharedFile = Callable[[str], Path]


@dataclass
class ConformanceRig:
    """A driver streaming from its simulator, and the simulator's fault controls.

    ``inject_malformed(n)`` makes ``n`` undecodable messages reach the driver through its real
    input path; ``pause()`` stops the stream so that nothing more arrives; ``close()`` stops the
    simulator (the suite closes the driver itself).
    """

    driver: "Driver"
    performer_id: str
    inject_malformed: Callable[[int], None]
    pause: Callable[[], None]
    close: Callable[[], None]


def hid_rig(make_device: "Callable[[], SimulatedHidDevice]",
            make_driver: "Callable[[str], Driver]", bad_report: bytes) -> ConformanceRig:
    """A HID driver on a simulated controller served over loopback TCP (as the CLI pair runs).

    ``make_driver(endpoint)`` builds the driver on a ``tcp://`` endpoint; ``bad_report`` is an
    input report the driver's protocol must reject.
    """
    from simulators.joycon.hidsim import BackgroundServer

    devices: list[SimulatedHidDevice] = []

    def device() -> "SimulatedHidDevice":
        devices.append(make_device())
        return devices[-1]

    server = BackgroundServer(device)
    driver = make_driver(server.endpoint)

    def inject(n: int) -> None:
        for _ in range(n):
            devices[-1].inject(bad_report)

    return ConformanceRig(driver, getattr(driver.consumer, "performer_id", "p1"), inject,
                          pause=lambda: devices[-1].drop(10**9), close=server.close)


def one_sensor_suit(tmp_dir: Path, serial: str, sensor_id: str) -> Path:
    """A suit placing one HID controller (``serial``, samples named ``sensor_id``) on the pelvis,
    calibrated in 0.3 s."""
    path = tmp_dir / "one-sensor-suit.toml"
    path.write_text(f'[suit]\nname = "conformance"\ncalibration_s = 0.3\n\n'
                    f'[sensors.pelvis]\nhid_serial = "{serial}"\nid = "{sensor_id}"\n')
    return path
