"""How strong are the targets' highlights? The GGX lobe of ``[lighting] target_specular`` /
``target_roughness`` evaluated per camera, target and frame from the scenario's geometry (no render).

Usage: PYTHONPATH=. python scripts/check_target_gloss.py SCENARIO [SPECULAR,ROUGHNESS ...]

For each camera and owner (car, head) prints the largest *lift*: the highlight's radiance over the
card's white radiance (the key light's diffuse part plus the ambient), i.e. how far towards white
the black print is raised (0 = matte; >= ~1 the card is washed out), the number of cards whose lift
exceeds 0.5, the longest run of consecutive frames above 0.5, and the brightest card's lift per
frame. Without pairs it uses the scenario's own values.

Model (as synthetic/render.py builds the material): lit part ``(1 - s) * diffuse + s * glossy``,
white GGX (Cycles: alpha = roughness^2, Fresnel 1), the key sun normalised so a white diffuse card
facing it has radiance ``1 - ambient``: glossy radiance ``s * pi * (1 - ambient) * D(h) /
(4 cos_o)`` (Smith shadowing ~1 near the mirror direction, so a slight over-estimate at grazing
angles). Every card facing both the camera and the light is counted: the image bounds and
occlusion are not checked (a card outside the view or behind the airbag still shows). Cycles' sampling noise and the sensor are not modelled; the renders agree by eye
(docs/synthetic.md).
"""
import sys

import numpy as np

from synthetic.scenario import load_scenario
from synthetic.scene import build_world


def ggx_d(cos_h, alpha):
    """GGX normal distribution D(h) for the cosine between normal and half vector."""
    a2 = alpha * alpha
    return a2 / (np.pi * (cos_h ** 2 * (a2 - 1.0) + 1.0) ** 2)


def card_lift(n, V, L, specular, roughness, ambient):
    """Highlight radiance over the card's white radiance.

    Parameters
    ----------
    n, V : ndarray, shape (..., 3)
        Card normal and unit direction card -> camera (car frame).
    L : ndarray, shape (3,)
        Unit direction towards the key light (car frame).
    specular, roughness, ambient : float
        ``target_specular``, ``target_roughness``, the scenario's ambient share.

    Returns
    -------
    ndarray, shape (...)
        0 where the card faces away from the camera or the light.
    """
    cos_o, cos_i = (n * V).sum(-1), (n * L).sum(-1)
    H = V + L
    H = H / np.linalg.norm(H, axis=-1, keepdims=True)
    cos_h = (n * H).sum(-1)
    seen = (cos_o > 0.05) & (cos_i > 0)
    glossy = specular * np.pi * (1 - ambient) * ggx_d(cos_h, roughness ** 2) / (4 * np.clip(cos_o, 0.05, 1))
    white = (1 - specular) * (1 - ambient) * np.clip(cos_i, 0, 1) + ambient
    return np.where(seen, glossy / white, 0.0)


def longest_run(mask):
    best = cur = 0
    for x in mask:
        cur = cur + 1 if x else 0
        best = max(best, cur)
    return best


def main(argv):
    sc = load_scenario(argv[0])
    pairs = [tuple(map(float, p.split(","))) for p in argv[1:]] or [
        (sc.lighting.target_specular, sc.lighting.target_roughness)]
    world = build_world(sc)
    amb = min(sc.lighting.ambient, 0.9)
    L = np.asarray(sc.lighting.key_from_car, float)
    L /= np.linalg.norm(L)
    n_frames = len(world.frames)
    for cid, T_car_from_cam in world.T_car_from_cam.items():
        for owner, ts in world.targets.items():
            T = (np.broadcast_to(np.eye(4), (n_frames, 4, 4)) if owner == "car"
                 else world.T_car_from_body[owner])
            c_mm = np.einsum("fij,nj->fni", T[:, :3, :3], ts.centres_mm) + T[:, None, :3, 3]
            n = np.einsum("fij,nj->fni", T[:, :3, :3], ts.normals)
            V = T_car_from_cam[:, None, :3, 3] - c_mm
            V /= np.linalg.norm(V, axis=-1, keepdims=True)
            for s, r in pairs:
                lift = card_lift(n, V, L, s, r, amb)
                runs = np.array([longest_run(lift[:, k] > 0.5) for k in range(lift.shape[1])])
                k = int(np.argmax(lift.max(0)))
                print(f"{cid} {owner} specular {s} roughness {r}: max lift {lift.max():.2f}, "
                      f"cards > 0.5: {int((runs > 0).sum())} of {len(runs)}, longest run {runs.max()} frames; "
                      f"brightest {ts.ids[k]}: " + " ".join(f"{x:.2f}" for x in lift[:, k]))


if __name__ == "__main__":
    main(sys.argv[1:])
