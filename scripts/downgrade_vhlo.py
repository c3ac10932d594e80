"""Make an artifact exported by a newer jax readable by jax 0.10 *without* that newer jax.

`scripts/retarget_base.py` is the normal way (run it under the jax that exported the artifact).
This is the fallback for an artifact whose exporting jax is not at hand: the only op in the VHLO
of a jax 0.11.2 export that jax 0.10.2 lacks is `vhlo.custom_call_v2` (jax's `shape_assertion` checks of the
symbolic batch size), which is `custom_call_v1` plus a `result_tilings` attribute. When every such
attribute is empty the two are the same op, so the module is printed as VHLO text by a newer MLIR
(`iree-opt` from `pip install iree-base-compiler`, a dev-only tool: it reads VHLO bytecode of
any StableHLO version), each v2 is rewritten as v1 (refused if any `result_tilings` is not empty),
and this jax re-serializes it for StableHLO `STABLEHLO_TARGET` and reads it back.

    pip install iree-base-compiler   # in a separate venv is fine; only the iree-opt binary is used
    python scripts/downgrade_vhlo.py --iree-opt /path/to/iree-opt bcp_jax/assets/base/flow bcp_jax/assets/base/act
"""
from __future__ import annotations

import argparse
import dataclasses
import os
import re
import subprocess
import sys
import tempfile

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

import jax  # noqa: E402


def downgrade(directory: str, iree_opt: str) -> int:
    from jax._src.interpreters import mlir
    from jax._src.lib import _jax

    from bcp_jax.base.export import STABLEHLO_TARGET, read_exported, replace_exported, serialize_stablehlo

    exp, _ = read_exported(directory)
    with tempfile.TemporaryDirectory() as tmp:
        src, txt = os.path.join(tmp, "module.mlirbc"), os.path.join(tmp, "module.mlir")
        with open(src, "wb") as f:
            f.write(exp.mlir_module_serialized)
        subprocess.run([iree_opt, src, "-o", txt], check=True)
        with open(txt) as f:
            text = f.read()
    calls = text.count('"vhlo.custom_call_v2"')
    text = text.replace('"vhlo.custom_call_v2"', '"vhlo.custom_call_v1"')
    text, empty = re.subn(r", result_tilings = #vhlo\.array_v1<\[\]>", "", text)
    if empty != calls or "result_tilings" in text:
        raise SystemExit(f"{directory}: {calls} custom_call_v2 but {empty} empty result_tilings: not the same op as v1")
    blob = serialize_stablehlo(text, STABLEHLO_TARGET, with_sdy=False)  # the module has no Shardy ops
    with mlir.make_ir_context():
        _jax.mlir.deserialize_portable_artifact(blob)  # this jax reads it back
    man = replace_exported(directory, dataclasses.replace(exp, mlir_module_serialized=blob), STABLEHLO_TARGET,
                           target=STABLEHLO_TARGET,
                           how=f"scripts/downgrade_vhlo.py: {calls} vhlo.custom_call_v2 -> v1 (empty result_tilings)")
    print(f"{directory}: {calls} custom_call_v2 -> v1, StableHLO {STABLEHLO_TARGET}, sha256 {man['sha256'][:12]}")
    return calls


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("dirs", nargs="+")
    p.add_argument("--iree-opt", default="iree-opt", help="path of iree-opt (pip install iree-base-compiler)")
    args = p.parse_args(argv)
    for d in args.dirs:
        downgrade(d, args.iree_opt)
    return 0


if __name__ == "__main__":
    sys.exit(main())
