"""Build a synthetic SMPL-X model file with the official keys and shapes (for tests only).

Real SMPL-X files are licence-restricted; this one is random but structurally identical, so the
`smplx` package loads it and serves as the reference implementation.
"""

from __future__ import annotations

import numpy as np

from mi_msdi.body.models import SMPLX_PARENTS

V, F, NJ = 10475, 20908, 55


def make_smplx_npz(path, seed: int = 0, num_dirs: int = 20) -> str:
    rng = np.random.default_rng(seed)
    # a body-sized random cloud; joints regressed from random local vertex sets
    v = rng.normal(size=(V, 3)) * np.array([0.25, 0.6, 0.12])
    f = rng.integers(0, V, size=(F, 3)).astype(np.int64)
    Jreg = np.zeros((NJ, V))
    for j in range(NJ):
        idx = rng.choice(V, 8, replace=False)
        Jreg[j, idx] = rng.dirichlet(np.ones(8))
    weights = rng.dirichlet(np.ones(4) * 0.5, size=V)
    W = np.zeros((V, NJ))
    for i in range(V):
        js = rng.choice(NJ, 4, replace=False)
        W[i, js] = weights[i]
    kintree = np.stack([np.array(SMPLX_PARENTS), np.arange(NJ)]).astype(np.int64)
    kintree[0, 0] = 4294967295  # as stored in the official files (uint32 -1)
    np.savez(
        path,
        v_template=v,
        f=f,
        shapedirs=rng.normal(scale=0.01, size=(V, 3, num_dirs)),
        posedirs=rng.normal(scale=0.01, size=(V, 3, (NJ - 1) * 9)),
        J_regressor=Jreg,
        weights=W,
        kintree_table=kintree,
        hands_componentsl=rng.normal(size=(45, 45)),
        hands_componentsr=rng.normal(size=(45, 45)),
        hands_meanl=rng.normal(scale=0.2, size=45),
        hands_meanr=rng.normal(scale=0.2, size=45),
        lmk_faces_idx=rng.integers(0, F, size=51),
        lmk_bary_coords=rng.dirichlet(np.ones(3), size=51),
        dynamic_lmk_faces_idx=rng.integers(0, F, size=(79, 17)),
        dynamic_lmk_bary_coords=rng.dirichlet(np.ones(3), size=(79, 17)),
    )
    return str(path)
