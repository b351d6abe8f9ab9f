"""``palpate devices``: the serial ports this machine has."""

from __future__ import annotations

import json


def register(sub) -> None:
    p = sub.add_parser(
        "devices",
        help="list serial ports with their descriptions",
        description="List the serial ports pyserial finds (USB, ACM, built-in), with their descriptions. "
                    "Emulator links (ptys) are not listed; pass them to --port directly.",
    )
    p.add_argument("--json", action="store_true", help="print JSON instead of a table")
    p.set_defaults(handler=run)


def run(args) -> int:
    from serial.tools import list_ports

    ports = [
        {"port": p.device, "description": p.description or "", "hwid": p.hwid or ""}
        for p in sorted(list_ports.comports(), key=lambda p: p.device)
    ]
    if args.json:
        print(json.dumps({"ports": ports}))
        return 0
    if not ports:
        print("no serial ports found (is the sensor plugged in?)")
        return 0
    width = max(len(p["port"]) for p in ports)
    for p in ports:
        print(f"{p['port']:<{width}}  {p['description']}  [{p['hwid']}]")
    return 0
