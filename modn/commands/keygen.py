"""A new MAVLink 2 signing key: 32 random bytes in a file only its owner may read (docs/security.md).

    modn keygen --out fleet.key
    modn sitl --signing-key fleet.key ...; modn onboard --signing-key fleet.key ...;
    modn fly --signing-key fleet.key ...

The file is created with mode 0600 (never readable by others, whatever the umask) and an existing
file is never overwritten. The key is never printed: what is printed is the file and a
fingerprint (the first 8 hex digits of its SHA-256), so two machines can be compared without
showing the key. Install it on the vehicles with MAVProxy's `signing setup` (docs/security.md).
"""
from __future__ import annotations


def add_arguments(p) -> None:
    p.add_argument("--out", required=True, metavar="KEY", help="the key file to create (refused if it exists)")


def run(args) -> int:
    import hashlib
    import json

    from wire.signing import load_key, random_key, write_key

    write_key(args.out, random_key())
    key = load_key(args.out, flag="--out")  # read back through the loader every command uses
    print(json.dumps({"key_file": args.out, "bytes": len(key), "mode": "0600",
                      "fingerprint": hashlib.sha256(key).hexdigest()[:8]}))
    return 0
