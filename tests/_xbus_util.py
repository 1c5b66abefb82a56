"""Test helpers for the Xbus part: golden-text printing of MTData2, and a simulator→driver chain.

The golden decodes of the MTi-G-710 captures (einride/xsens-go) are Go ``%v`` text; writing our
decoded values in that text and comparing whole files checks every value exactly.
"""

from __future__ import annotations

from drivers.xbus import protocol as xp

#: Items whose golden label names the coordinate system.
_WITH_COORDS = {"Quaternion", "RotationMatrix", "EulerAngles", "VelocityXYZ"}


def go_float(x: float) -> str:
    """Go's shortest ``%v`` of a float64: ``%e`` when the exponent is < -4 or >= 6, else plain."""
    r = repr(float(x))
    if r in ("inf", "-inf", "nan"):
        return {"inf": "+Inf", "-inf": "-Inf", "nan": "NaN"}[r]
    mant, _, exp = r.partition("e")
    neg = mant.startswith("-")
    digits = mant.lstrip("-").replace(".", "")
    point = mant.lstrip("-").find(".")
    point = len(mant.lstrip("-")) if point < 0 else point
    e10 = point + (int(exp) if exp else 0)
    stripped = digits.lstrip("0")
    e10 -= len(digits) - len(stripped)
    digits = stripped.rstrip("0") or "0"
    if digits == "0":
        return "-0" if neg else "0"
    sign = "-" if neg else ""
    e = e10 - 1
    if e < -4 or e >= 6:
        m = digits[0] + ("." + digits[1:] if len(digits) > 1 else "")
        return f"{sign}{m}e{'-' if e < 0 else '+'}{abs(e):02d}"
    if e10 <= 0:
        return f"{sign}0.{'0' * -e10}{digits}"
    if e10 >= len(digits):
        return f"{sign}{digits}{'0' * (e10 - len(digits))}"
    return f"{sign}{digits[:e10]}.{digits[e10:]}"


def label(xdi: int) -> str:
    spec = xp.FIELDS[xdi & xp.XDI_FIELD_MASK]
    if spec.kind != "float":
        return spec.name
    tags = []
    if spec.name in _WITH_COORDS:
        tags.append(xp.COORD_NAMES[xdi & xp.XDI_COORD_MASK])
    tags.append(xp.PRECISION_NAMES[xdi & xp.XDI_PREC_MASK])
    return f"{spec.name}({','.join(tags)})"


def _utc(v: dict) -> str:
    base = f"{v['year']:04d}-{v['month']:02d}-{v['day']:02d}T{v['hour']:02d}:{v['minute']:02d}:{v['second']:02d}"
    frac = f"{v['ns']:09d}".rstrip("0")
    return base + (f".{frac}" if frac else "") + "Z"


def format_item(item: xp.DataItem) -> list[str]:
    spec = item.spec
    lines = [label(item.xdi) + ":"]
    if spec.kind == "float":
        for lab, val in zip(spec.labels, item.value):
            lines.append(f"  {lab + ':' if lab else ''}{go_float(val)}")
    elif spec.kind == "uint":
        lines.append(f"  {item.value}")
    elif spec.kind == "bits":
        lines.append(f"  {item.value:0{8 * spec.size}b}")
    elif spec.kind == "utc":
        lines.append(f"  {_utc(item.value)}")
    elif spec.kind == "gnss_pvt":
        lines += [f"  {k}:{v}" for k, v in item.value.items()]
    elif spec.kind == "gnss_sat":
        lines += [f"  {k}:{item.value[k]}" for k in ("ITOW", "NumSVS", "Res1", "Res2", "Res3")]
    return lines


def format_messages(items_per_message: list[list[xp.DataItem]]) -> str:
    out = []
    for items in items_per_message:
        for it in items:
            out += format_item(it)
        out.append("")
    return "\n".join(out) + "\n"


def format_output_config(pairs: list[tuple[int, int]]) -> str:
    out = []
    for xdi, rate in pairs:
        out.append(label(xdi) + ":")
        out.append("  Max" if rate == 0xFFFF else f"  {rate} Hz")
    return "\n".join(out)


def run_chain(recordings, body, *, raw: bool = False, speed: float = 4.0, precision: int = 0,
              calibration_s: float = 2.0, filter: str = "madgwick", tmpdir: str = "/tmp",
              timeout_s: float = 60.0, heading: str | float = "movement", max_wait_s: float = 60.0):
    """Stream recordings through virtual MTis on ptys into an XbusDriver until they are all sent.

    Returns (frames, driver, simulators).  The first recording is the driver's reference sensor.
    Every sensor streams its whole recording, so none is ever stalled: the driver waits for each
    up to ``max_wait_s`` of stream time (a minute).  The driver's own default (0.1 s) suits a live
    suit; here the simulators share this process and its GIL with the test, and on a loaded
    machine one sensor's thread can fall a quarter second (wall) behind the reference's, which
    at 4x playback is a second of stream: a driver judging it stalled builds frames from its
    stale orientation and the chain's accuracy checks fail for a correct program.
    """
    import time

    from drivers.xbus.device import MtiDevice
    from drivers.xbus.driver import XbusDriver
    from simulators.xbus.virtual import VirtualMti

    sims = [VirtualMti(r, link=f"{tmpdir}/mti-{r.sensor_id}", speed=speed) for r in recordings]
    for s in sims:
        s.start()
    devices = [MtiDevice(s.path, s.rec.sensor_id, precision=precision, quaternion=not raw) for s in sims]
    driver = XbusDriver(devices, body, "p1", filter=filter, calibration_s=calibration_s, max_wait_s=max_wait_s,
                        heading=heading)
    frames = []
    try:
        driver.connect()
        deadline = time.monotonic() + timeout_s
        idle = 0
        while time.monotonic() < deadline:
            got = driver.read(0.1)
            frames += got
            if all(s.finished for s in sims):
                idle = idle + 1 if not got else 0
                if idle >= 3:
                    break
    finally:
        driver.close()
        for s in sims:
            s.stop()
    return frames, driver, sims
