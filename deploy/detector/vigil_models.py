"""Segmentation models behind one small interface, so the detector process does not care which.

A model is any object with

    name: str                      # shown in logs and in the summary
    full_resolution: bool          # True: give it the whole frame; False: the frame subsampled
                                   # to the mask resolution (cheaper for pixel-wise models)
    segment(rgb, depth_m, queries) -> list of 2-D arrays, one per query, in the queries' order

where `rgb` is a (H, W, 3) uint8 array (RGB), `depth_m` a (H, W) float32 array in metres (0 = no
measurement) and `queries` the active text queries. Each returned mask is either float in
[0, 1] or uint8 in 0..255 (likelihood that the pixel shows something the query names); all masks
have the same shape, at most the input's. The detector process checks the output (count, shape,
dtype, finiteness), converts it to u8 and resamples it to the mask resolution on the wire.

Built in:
- `ColourThresholdModel` ("colour"): queries mapped to HSV ranges from the configuration. No
  learning and no GPU: it proves the protocol end to end and finds the saturated objects of the
  synthetic world (plants, books, chair seats, shirts).
- `Sam3Model` ("sam3"): SAM 3 (Meta's text-prompted concept segmenter) through Hugging Face
  transformers, loaded from a local weights directory. It refuses to start, with a clear
  message, when torch/transformers or the weights are missing; it never downloads.
- `load_model("package.module:Class", ...)`: any other model that follows the interface.
"""

import importlib
import math
import os

import numpy as np


class ModelUnavailable(Exception):
    """The configured model cannot run here (package, weights or configuration missing)."""


# Default colour queries: hue ranges in degrees (wrapping through 0 when lo > hi), minimum
# saturation and value, and the soft margins that turn the thresholds into likelihoods (0.5 on
# the threshold itself, the agent's default fusion cut). Chosen from the synthetic world's
# palette (sensors/src/world/texture.rs): saturated red, blue, green and yellow are objects
# (books, chair seats, plants, shirts); walls, floors and the wood of shelves are grey or an
# orange-brown of hue 20-35 deg that none of these ranges take.
DEFAULT_COLOUR_QUERIES = [
    {"text": "red things", "hue_deg": [345.0, 12.0], "min_saturation": 0.55, "min_value": 0.2},
    {"text": "green things", "hue_deg": [80.0, 170.0], "min_saturation": 0.35, "min_value": 0.12},
    {"text": "blue things", "hue_deg": [200.0, 250.0], "min_saturation": 0.45, "min_value": 0.15},
    {"text": "yellow things", "hue_deg": [42.0, 65.0], "min_saturation": 0.55, "min_value": 0.3},
]
DEFAULT_SOFT_HUE_DEG = 6.0
DEFAULT_SOFT_SV = 0.08


def rgb_to_hsv(rgb):
    """(H, W, 3) uint8 RGB -> hue in degrees [0, 360), saturation and value in [0, 1] (float32)."""
    f = rgb.astype(np.float32) * (1.0 / 255.0)
    r, g, b = f[..., 0], f[..., 1], f[..., 2]
    mx = np.maximum(np.maximum(r, g), b)
    mn = np.minimum(np.minimum(r, g), b)
    c = mx - mn
    safe_c = np.where(c > 0, c, 1.0)
    h = np.where(
        mx == r,
        np.mod((g - b) / safe_c, 6.0),
        np.where(mx == g, (b - r) / safe_c + 2.0, (r - g) / safe_c + 4.0),
    )
    h = np.where(c > 0, h * 60.0, 0.0).astype(np.float32)
    s = np.where(mx > 0, c / np.where(mx > 0, mx, 1.0), 0.0).astype(np.float32)
    return h, s, mx


def _ramp(x, threshold, soft):
    """0 well below `threshold`, 0.5 on it, 1 well above (linear over +-soft)."""
    if soft <= 0:
        return (x >= threshold).astype(np.float32)
    return np.clip((x - threshold) / (2.0 * soft) + 0.5, 0.0, 1.0)


class ColourRange:
    """One query's colour: a hue interval plus minimum saturation and value."""

    def __init__(self, text, hue_deg, min_saturation, min_value):
        if not isinstance(text, str) or not text.strip():
            raise ValueError("colour query needs a non-empty text")
        if len(hue_deg) != 2 or not all(isinstance(v, (int, float)) for v in hue_deg):
            raise ValueError("colour query %r: hue_deg must be [lo, hi] in degrees" % text)
        lo, hi = float(hue_deg[0]), float(hue_deg[1])
        if not (0 <= lo < 360 and 0 <= hi < 360):
            raise ValueError("colour query %r: hue_deg values must be in [0, 360)" % text)
        for name, v in (("min_saturation", min_saturation), ("min_value", min_value)):
            if not isinstance(v, (int, float)) or not 0 <= v <= 1:
                raise ValueError("colour query %r: %s must be in [0, 1]" % (text, name))
        self.text = text.strip()
        self.lo, self.hi = lo, hi
        self.min_saturation = float(min_saturation)
        self.min_value = float(min_value)

    def likelihood(self, h, s, v, soft_hue, soft_sv):
        # Signed distance (deg) inside the hue interval, wrapping through 0 when lo > hi.
        width = (self.hi - self.lo) % 360.0
        into = np.mod(h - self.lo, 360.0)  # 0..360 from lo
        # Inside: distance to the nearer end; outside: minus the distance to the nearer end.
        inside = into <= width
        d_in = np.minimum(into, width - into)
        d_out = np.minimum(into - width, 360.0 - into)
        d = np.where(inside, d_in, -d_out)
        hue = _ramp(d, 0.0, soft_hue)
        return hue * _ramp(s, self.min_saturation, soft_sv) * _ramp(v, self.min_value, soft_sv)


class ColourThresholdModel:
    """Queries -> HSV ranges. A query the configuration does not name gets an all-zero mask
    (and the detector logs it once per query set)."""

    name = "colour"
    full_resolution = False

    def __init__(self, queries=None, soft_hue_deg=DEFAULT_SOFT_HUE_DEG, soft_sv=DEFAULT_SOFT_SV):
        entries = DEFAULT_COLOUR_QUERIES if queries is None else queries
        self.ranges = {}
        for e in entries:
            unknown = set(e) - {"text", "hue_deg", "min_saturation", "min_value"}
            if unknown:
                raise ValueError("colour query: unknown keys %s" % sorted(unknown))
            r = ColourRange(e.get("text"), e.get("hue_deg", []), e.get("min_saturation"), e.get("min_value"))
            key = r.text.lower()
            if key in self.ranges:
                raise ValueError("colour query %r given twice" % r.text)
            self.ranges[key] = r
        if not math.isfinite(soft_hue_deg) or soft_hue_deg < 0 or not math.isfinite(soft_sv) or soft_sv < 0:
            raise ValueError("colour soft margins must be finite and >= 0")
        self.soft_hue = float(soft_hue_deg)
        self.soft_sv = float(soft_sv)

    def knows(self, query):
        return query.strip().lower() in self.ranges

    def segment(self, rgb, depth_m, queries):
        h, s, v = rgb_to_hsv(rgb)
        out = []
        for q in queries:
            r = self.ranges.get(q.strip().lower())
            if r is None:
                out.append(np.zeros(rgb.shape[:2], dtype=np.float32))
                continue
            m = r.likelihood(h, s, v, self.soft_hue, self.soft_sv)
            # No depth, no 3D point: say so rather than let the agent discard it silently.
            m = np.where(depth_m > 0, m, 0.0)
            out.append(m.astype(np.float32))
        return out


class Sam3Model:
    """SAM 3 through Hugging Face transformers (`Sam3Model`, `Sam3Processor`), weights from a
    local directory (what `huggingface-cli download facebook/sam3 --local-dir DIR` leaves).

    Per query, the likelihood of a pixel is the highest score of the instances whose mask covers
    it (0 elsewhere), so a confident instance reads as a confident mask."""

    name = "sam3"
    full_resolution = True

    def __init__(self, weights, device="cuda", score_threshold=0.3, mask_threshold=0.5):
        if not weights:
            raise ModelUnavailable(
                "model sam3 needs its weights: set model.weights (or --weights) to the directory "
                "holding config.json and the checkpoint of facebook/sam3"
            )
        if not os.path.isfile(os.path.join(weights, "config.json")):
            raise ModelUnavailable("model sam3: no config.json in weights directory %r" % weights)
        try:
            import torch  # noqa: PLC0415 (optional, heavy: only when this model is chosen)
            from transformers import Sam3Model as HfSam3Model  # noqa: PLC0415
            from transformers import Sam3Processor  # noqa: PLC0415
        except ImportError as e:
            raise ModelUnavailable(
                "model sam3 needs torch and transformers with SAM 3 support "
                "(pip install -r deploy/detector/requirements-sam3.txt): %s" % e
            ) from e
        if device.startswith("cuda") and not torch.cuda.is_available():
            raise ModelUnavailable("model sam3: device %r asked for but CUDA is not available" % device)
        self._torch = torch
        self.device = device
        self.score_threshold = float(score_threshold)
        self.mask_threshold = float(mask_threshold)
        self.processor = Sam3Processor.from_pretrained(weights, local_files_only=True)
        self.model = HfSam3Model.from_pretrained(weights, local_files_only=True).to(device).eval()

    def segment(self, rgb, depth_m, queries):
        torch = self._torch
        hh, ww = rgb.shape[:2]
        out = []
        for q in queries:
            inputs = self.processor(images=rgb, text=q, return_tensors="pt").to(self.device)
            with torch.no_grad():
                outputs = self.model(**inputs)
            result = self.processor.post_process_instance_segmentation(
                outputs,
                threshold=self.score_threshold,
                mask_threshold=self.mask_threshold,
                target_sizes=[(hh, ww)],
            )[0]
            like = np.zeros((hh, ww), dtype=np.float32)
            masks = result.get("masks")
            scores = result.get("scores")
            if masks is not None and len(masks):
                m = masks.detach().to("cpu").numpy().astype(bool)
                sc = scores.detach().to("cpu").float().numpy()
                for k in range(m.shape[0]):
                    like = np.where(m[k], np.maximum(like, sc[k]), like)
            out.append(like)
        return out


def load_model(name, model_cfg, colour_cfg):
    """The model named `name`: "colour", "sam3" or "package.module:Class" (constructed with the
    [model] table's `options`). Raises ModelUnavailable with the reason when it cannot run."""
    if name == "colour":
        try:
            return ColourThresholdModel(
                colour_cfg.get("query"),
                colour_cfg.get("soft_hue_deg", DEFAULT_SOFT_HUE_DEG),
                colour_cfg.get("soft_sv", DEFAULT_SOFT_SV),
            )
        except (ValueError, TypeError) as e:
            raise ModelUnavailable("colour model configuration: %s" % e) from e
    if name == "sam3":
        return Sam3Model(
            model_cfg.get("weights", ""),
            model_cfg.get("device", "cuda"),
            model_cfg.get("score_threshold", 0.3),
            model_cfg.get("mask_threshold", 0.5),
        )
    if ":" in name:
        mod_name, _, cls_name = name.partition(":")
        try:
            cls = getattr(importlib.import_module(mod_name), cls_name)
        except (ImportError, AttributeError) as e:
            raise ModelUnavailable("model %r cannot be loaded: %s" % (name, e)) from e
        model = cls(**model_cfg.get("options", {}))
        if not callable(getattr(model, "segment", None)):
            raise ModelUnavailable("model %r has no segment(rgb, depth_m, queries)" % name)
        return model
    raise ModelUnavailable("unknown model %r: use colour, sam3 or package.module:Class" % name)
