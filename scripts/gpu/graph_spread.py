"""Graph vs eager on one device, against the run-to-run spread of eager alone, after 1..N control steps.

python scripts/gpu/graph_spread.py cuda:0 [STEPS...]   (writes one line per step count)"""
import sys
import tempfile
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[2] / "tests"))
import test_plm_env as t  # noqa: E402

from decplm.usd.scene import SceneConfig, write_scene_usd  # noqa: E402

device = sys.argv[1]
scene = write_scene_usd(Path(tempfile.mkdtemp()) / "box2.usda", SceneConfig(payload="box", robot_count=2))
for steps in [int(s) for s in sys.argv[2:]] or [1, 4, 12]:
    a, b = (t._critic_after_steps(scene, device, False, steps) for _ in range(2))
    g = t._critic_after_steps(scene, device, True, steps)
    print(f"{device} steps={steps}: eager-eager {np.max(np.abs(a - b)):.3e}  graph-eager {np.max(np.abs(g - a)):.3e}", flush=True)
