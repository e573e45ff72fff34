"""``rig devices``: the video devices, serial ports and audio inputs this machine has."""

from __future__ import annotations

import glob
import json
import os


def register(sub) -> None:
    p = sub.add_parser(
        "devices",
        description="List V4L2 video devices (/dev/video*, with the driver's card name), "
        "serial ports (USB adapters with vendor:product and serial number) and audio inputs "
        "(PortAudio devices with input channels), to fill in a rig config's camera URIs, "
        "metronome port and [audio] device.",
    )
    p.add_argument(
        "--json",
        action="store_true",
        help="print the lists as one JSON object: video (device, name, uri) and serial "
        "(device, description, hwid)",
    )
    p.set_defaults(func=run)


def _video_devices() -> list[tuple[str, str]]:
    out = []
    for dev in sorted(glob.glob("/dev/video*"), key=lambda p: (len(p), p)):
        name_file = f"/sys/class/video4linux/{os.path.basename(dev)}/name"
        try:
            with open(name_file) as f:
                name = f.read().strip()
        except OSError:
            name = "?"
        out.append((dev, name))
    return out


def _serial_ports() -> list[tuple[str, str, str]]:
    from serial.tools import list_ports

    return [(p.device, p.description or "", p.hwid or "") for p in sorted(list_ports.comports())]


def _uri(dev: str) -> str:
    return f"v4l2:{dev}?width=512&height=384&fps=300&fourcc=GREY"


def run(args) -> int:
    videos = _video_devices()
    if args.json:
        doc = {
            "video": [{"device": d, "name": n, "uri": _uri(d)} for d, n in videos],
            "serial": [
                {"device": d, "description": desc, "hwid": hw} for d, desc, hw in _serial_ports()
            ],
        }
        print(json.dumps(doc, indent=1))
        return 0
    print(f"video devices ({len(videos)}):")
    for dev, name in videos:
        print(f"  {dev:16s} {name}    uri: {_uri(dev)}")
    if not videos:
        print("  none (a sim: or file: camera URI needs none)")
    ports = _serial_ports()
    print(f"serial ports ({len(ports)}):")
    for dev, desc, hwid in ports:
        print(f"  {dev:16s} {desc}  [{hwid}]")
    if not ports:
        print("  none (use metronome port = \"sim\" for the virtual metronome)")
    _print_audio_inputs()
    return 0


def _print_audio_inputs() -> None:
    from visemecap.rig.audio.source import AudioUnavailable, list_audio_inputs

    try:
        inputs = list_audio_inputs()
    except AudioUnavailable as exc:
        print(f"audio inputs: unknown ({exc})")
        return
    print(f"audio inputs ({len(inputs)}):")
    for a in inputs:
        print(
            f"  {a.index:<3d} {a.name}  [{a.host_api}, {a.channels} ch, "
            f"{a.default_samplerate:g} Hz]    device = \"{a.name}\""
        )
    if not inputs:
        print('  none (use [audio] device = "sim" for the virtual microphone)')
