"""The reference replay of a stored view with torchvision, as
docs/DATASET_FORMAT.md states it: colour jitter on the original in the
stored order, then affine, perspective and resized crop (bilinear, fill 0).
torchvision resamples three times; the package's views warp once by the
composed matrix (sharper, same geometry). Needs torch and torchvision."""

from typing import Any, Dict


def replay(img: Any, view: Dict[str, Any], jitter: bool = True) -> Any:
    """View ``view`` (one ``view1``/``view2`` entry of ``aug.json``) of
    ``img``, a float tensor (3, H, W) in [0, 1]; ``jitter=False`` leaves the
    colours alone (replaying an all-ones image gives the fill mask)."""
    import torchvision.transforms.functional as F
    from torchvision.transforms import InterpolationMode as IM

    j = view["jitter"]
    if jitter and j["applied"]:
        ops = [
            lambda x: F.adjust_brightness(x, j["brightness"]),
            lambda x: F.adjust_contrast(x, j["contrast"]),
            lambda x: F.adjust_saturation(x, j["saturation"]),
            lambda x: F.adjust_hue(x, j["hue"]),
        ]
        for op in j["order"]:
            img = ops[op](img)
    a, p, c = view["affine"], view["perspective"], view["crop"]
    if a["applied"]:
        img = F.affine(img, a["angle"], a["translate"], a["scale"], a["shear"], IM.BILINEAR, fill=0)
    if p["applied"]:
        img = F.perspective(img, p["startpoints"], p["endpoints"], IM.BILINEAR, fill=0)
    if c["applied"]:
        img = F.resized_crop(img, c["top"], c["left"], c["height"], c["width"], c["size"], IM.BILINEAR)
    elif list(c["size"]) != list(img.shape[-2:]):
        img = F.resize(img, c["size"], IM.BILINEAR)
    return img
