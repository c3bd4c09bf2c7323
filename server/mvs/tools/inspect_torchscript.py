#!/usr/bin/python3
"""Development aid: prints a frozen TorchScript module's code and the shape
(and, for small ones, the values) of its constants, e.g. the authors'
tandem_cva_mvsnet_*.pt. Needs Debian's python3-torch:

    /usr/bin/python3 server/mvs/tools/inspect_torchscript.py MODEL.pt [--code]

The project's importer (ImportTorchScriptWeights) is C++; this only helps
reading a new export's structure.
"""
import sys

import torch


def main() -> int:
    if len(sys.argv) < 2:
        print(__doc__)
        return 2
    module = torch.jit.load(sys.argv[1], map_location="cpu")
    code, constants = module.code_with_constants
    if "--code" in sys.argv[2:]:
        print(code)
    for name, value in sorted(constants.const_mapping.items(), key=lambda kv: int(kv[0][1:])):
        if isinstance(value, torch.Tensor):
            line = f"{name} {tuple(value.shape)} {value.dtype}"
            if value.numel() <= 8:
                line += " " + str(value.flatten().tolist())
            print(line)
        else:
            print(name, repr(value))
    return 0


if __name__ == "__main__":
    sys.exit(main())
