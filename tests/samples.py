"""Small samples shared by the tests."""

from pathlib import Path

from ferrofem.scene import load_scene

SCENES = Path(__file__).resolve().parents[1] / "scenes"


def tiny_sample(max_strain=0.04, step=0.02, **magnetics):
    """The quick sample cut to two random chains of 3 in 10 × 3 × 6 R, mesh 0.5 R.

    The demos' ``--tiny`` mode uses the same cut (demos/figures_common.py).
    """
    sc = load_scene(SCENES / "quick_sample.toml")
    d = sc.to_dict()
    d["matrix"]["size"] = [10.0, 3.0, 6.0]
    d["chains"].update(count=2, length=3)
    d["mesh"].update(size=0.5, far_size=1.0)
    d["load"].update(max_strain=max_strain, step=step)
    d["magnetics"].update(magnetics)
    return sc.replace(matrix=d["matrix"], chains=d["chains"], mesh=d["mesh"], load=d["load"],
                      magnetics=d["magnetics"])
