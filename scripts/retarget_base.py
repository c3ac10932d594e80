"""Rewrite exported base policies for an older StableHLO version, in place, and check that they
compute the same outputs as before on every local platform.

An artifact exported by a newer jax may use StableHLO ops an older jax cannot read; run this
under the jax that made the artifact (bcp_jax/base/export.py: STABLEHLO_TARGET, why):

    python scripts/retarget_base.py bcp_jax/assets/base/flow bcp_jax/assets/base/act
"""
from __future__ import annotations

import argparse
import os
import sys

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402


def outputs(exp, spec, device):
    """The artifact's outputs on a fixed random observation batch, computed on ``device``."""
    rng = np.random.default_rng(0)
    obs = {}
    for k, (shape, dtype) in spec.obs_shapes.items():
        shape = (4, *shape)
        if dtype == "bool":
            obs[k] = rng.random(shape) < 0.7
        elif dtype.startswith("int"):
            obs[k] = rng.integers(0, 2, shape).astype(dtype)
        else:
            obs[k] = rng.normal(size=shape).astype(dtype)
    with jax.default_device(device):
        out = exp.call({k: jnp.asarray(v) for k, v in obs.items()}, jax.random.key_data(jax.random.key(3)))
        return {k: np.asarray(v) for k, v in out.items()}


def main(argv=None) -> int:
    from bcp_jax.base.export import STABLEHLO_TARGET, read_exported, retarget_artifact, stablehlo_versions
    from bcp_jax.base.protocol import PolicySpec

    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("dirs", nargs="+", help="export directories")
    p.add_argument("--target", default=STABLEHLO_TARGET)
    args = p.parse_args(argv)
    print(f"jax {jax.__version__}, StableHLO {stablehlo_versions()}, target {args.target}")
    devices = [jax.devices("cpu")[0]] + [d for d in jax.devices() if d.platform != "cpu"][:1]
    for directory in args.dirs:
        before, man = read_exported(directory)
        spec = PolicySpec.from_dict(man["spec"])
        ref = {d.platform: outputs(before, spec, d) for d in devices}
        man = retarget_artifact(directory, args.target)
        after, _ = read_exported(directory)
        for d in devices:
            new = outputs(after, spec, d)
            diff = max(float(np.max(np.abs(new[k] - ref[d.platform][k]))) for k in new)
            print(f"{directory}: StableHLO {man['stablehlo']}, {d.platform} ({d.device_kind}): max |new - old| = {diff:.3g}")
            if diff > 0:
                print(f"{directory}: outputs changed on {d.platform}", file=sys.stderr)
                return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
