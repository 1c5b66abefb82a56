"""The small HID transport every HID driver talks through, and its hidapi implementation.

A driver needs only five operations from a HID device: read an input report, write an output
report, get and send a feature report, close.  :class:`HidTransport` names them, so that the same
driver code runs on a real device (:class:`HidapiTransport`, wrapping cython-hidapi's
``hid.device``), on a simulated device in the same process (``simulators.joycon`` /
``simulators.dualsense`` implement this interface directly), or on a simulated device in another
process over loopback TCP (:class:`drivers.hid_socket.SocketTransport`).

Reports are ``bytes`` with the report id at index 0, as hidapi returns them on Linux for devices
with numbered reports.  Every failure of the device (unplugged, not found, refused) is raised as
:class:`~coach_live.errors.DeviceError` with a one-line message.
"""


from __future__ import annotations

from typing import Protocol, runtime_checkable

from coach_live.errors import DeviceError


@runtime_checkable
class HidTransport(Protocol):
    """What a HID driver needs from a device (real, simulated, or remote)."""

    def read(self, size: int, timeout_ms: int) -> bytes:
        """Next input report (at most ``size`` bytes), or ``b""`` when none came within the timeout."""

    def write(self, data: bytes) -> int:
        """Send an output report (report id first); returns the number of bytes written."""

    def get_feature_report(self, report_id: int, size: int) -> bytes:
        """Read feature report ``report_id`` (report id first, ``size`` bytes at most)."""

    def send_feature_report(self, data: bytes) -> int:
        """Send a feature report (report id first)."""

    def close(self) -> None:
        """Release the device; safe to call twice."""


def enumerate_devices(vendor_id: int, product_ids: tuple[int, ...] | None = None) -> list[dict]:
    """hidapi's device descriptions for ``vendor_id`` (optionally only some product ids)."""
    hid = _import_hid()
    return [d for d in hid.enumerate(vendor_id, 0)
            if product_ids is None or d.get("product_id") in product_ids]


def _import_hid():
    try:
        import hid
    except ImportError as exc:  # pragma: no cover - hidapi is a declared dependency
        raise DeviceError(f"cannot use HID devices: {exc}; install it with 'pip install hidapi'") from exc
    return hid


class HidapiTransport:
    """A real HID device through cython-hidapi (``hid.device``), opened by path or by ids."""

    def __init__(self, path: bytes | None = None, vendor_id: int = 0, product_id: int = 0,
                 serial: str | None = None) -> None:
        hid = _import_hid()
        self._dev = hid.device()
        what = path.decode(errors="replace") if path else f"{vendor_id:04x}:{product_id:04x}"
        try:
            if path is not None:
                self._dev.open_path(path)
            else:
                self._dev.open(vendor_id, product_id, serial)
        except (OSError, ValueError) as exc:
            raise DeviceError(f"cannot open HID device {what}: {exc}; check that it is connected "
                              "and that you may access /dev/hidraw* (udev rule)") from exc
        self._what = what
        self._open = True

    @classmethod
    def find(cls, vendor_id: int, product_ids: tuple[int, ...], serial: str | None = None,
             what: str = "device") -> tuple["HidapiTransport", dict]:
        """Open the first matching device (by serial number when given) and its description."""
        found = enumerate_devices(vendor_id, product_ids)
        if serial:
            found = [d for d in found if (d.get("serial_number") or "") == serial]
        if not found:
            ids = ", ".join(f"{vendor_id:04x}:{p:04x}" for p in product_ids)
            which = f" with serial {serial!r}" if serial else ""
            raise DeviceError(f"no {what}{which} found (looked for USB/Bluetooth HID ids {ids}); "
                              "connect or pair it, or pass --device tcp://HOST:PORT for a simulator")
        info = found[0]
        return cls(path=info["path"]), info

    def _fail(self, op: str, exc: Exception) -> DeviceError:
        self._open = False
        return DeviceError(f"HID device {self._what} failed on {op} ({exc}); it was probably "
                           "unplugged: reconnect it")

    def read(self, size: int, timeout_ms: int) -> bytes:
        try:
            data = self._dev.read(size, timeout_ms)
        except (OSError, ValueError) as exc:
            raise self._fail("read", exc) from exc
        return bytes(data)

    def write(self, data: bytes) -> int:
        try:
            n = self._dev.write(bytes(data))
        except (OSError, ValueError) as exc:
            raise self._fail("write", exc) from exc
        if n < 0:
            raise self._fail("write", OSError("write returned -1"))
        return n

    def get_feature_report(self, report_id: int, size: int) -> bytes:
        try:
            return bytes(self._dev.get_feature_report(report_id, size))
        except (OSError, ValueError) as exc:
            raise self._fail("get_feature_report", exc) from exc

    def send_feature_report(self, data: bytes) -> int:
        try:
            return self._dev.send_feature_report(bytes(data))
        except (OSError, ValueError) as exc:
            raise self._fail("send_feature_report", exc) from exc

    def close(self) -> None:
        if self._open:
            self._open = False
            self._dev.close()
