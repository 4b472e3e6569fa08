"""The eight scene presets (Replica-like room0-2, office0-4) and the bare test room.

A preset fixes the room style, nominal size and furniture catalogue; the seed draws the exact
size (within +-0.3 m), the layout, the colours and the textures. ``build_spec(name, seed)`` is
deterministic: the same name and seed give the same scene dict.
"""

from __future__ import annotations

import zlib

import numpy as np

# name -> style, nominal room size [W, D, H] (m), number of furniture objects (lo, hi), floor
PRESET_PARAMS: dict[str, dict] = {
    "room0": {"style": "living", "size": (6.5, 5.0, 2.7), "objects": (9, 12), "floor": "wood"},
    "room1": {"style": "bedroom", "size": (5.0, 4.3, 2.6), "objects": (6, 9), "floor": "carpet"},
    "room2": {"style": "dining", "size": (7.0, 5.4, 2.9), "objects": (10, 14), "floor": "tiles"},
    "office0": {"style": "office", "size": (5.4, 4.4, 2.6), "objects": (6, 9), "floor": "carpet"},
    "office1": {"style": "office", "size": (7.6, 5.0, 2.8), "objects": (11, 15), "floor": "carpet"},
    "office2": {"style": "meeting", "size": (6.2, 5.6, 2.7), "objects": (8, 12), "floor": "wood"},
    "office3": {"style": "office", "size": (8.0, 5.2, 3.0), "objects": (12, 15), "floor": "tiles"},
    "office4": {"style": "lounge", "size": (4.6, 4.0, 2.5), "objects": (5, 8), "floor": "wood"},
}
PRESETS: tuple[str, ...] = tuple(PRESET_PARAMS)
MIN_OBJECTS = 5  # furniture pieces per room, at least
BARE = "bare"  # a plain textured box room without furniture (tests: exact ray-plane depth)

WOODS = [
    ([0.72, 0.53, 0.33], [0.45, 0.29, 0.15]),
    ([0.80, 0.66, 0.47], [0.58, 0.43, 0.27]),
    ([0.55, 0.36, 0.22], [0.32, 0.19, 0.10]),
    ([0.86, 0.78, 0.64], [0.66, 0.55, 0.40]),
]
FABRICS = [
    [0.35, 0.42, 0.58],
    [0.62, 0.30, 0.28],
    [0.40, 0.55, 0.40],
    [0.70, 0.62, 0.45],
    [0.45, 0.45, 0.48],
    [0.55, 0.40, 0.60],
    [0.25, 0.50, 0.55],
]
PAINTS = [
    [0.88, 0.86, 0.80],
    [0.80, 0.84, 0.86],
    [0.86, 0.80, 0.74],
    [0.78, 0.82, 0.74],
    [0.90, 0.88, 0.86],
    [0.84, 0.78, 0.80],
]
BRIGHT = [
    [0.85, 0.20, 0.18],
    [0.15, 0.45, 0.80],
    [0.95, 0.75, 0.15],
    [0.20, 0.65, 0.35],
    [0.55, 0.25, 0.65],
    [0.95, 0.50, 0.15],
    [0.10, 0.10, 0.12],
    [0.95, 0.95, 0.92],
]


def _seed_for(name: str, seed: int) -> int:
    return (zlib.crc32(name.encode()) * 1000003 + int(seed)) & 0x7FFFFFFF


class _Tex:
    """Texture factory bound to a random generator."""

    def __init__(self, rng: np.random.Generator):
        self.rng = rng

    def _s(self) -> int:
        return int(self.rng.integers(1 << 30))

    def _jit(self, c, a=0.05):
        return np.clip(np.asarray(c) + self.rng.uniform(-a, a, 3), 0, 1).round(4).tolist()

    def wood(self, along="s", plank=None):
        c1, c2 = WOODS[self.rng.integers(len(WOODS))]
        return {
            "type": "wood",
            "c1": self._jit(c1),
            "c2": self._jit(c2),
            "along": along,
            "plank": plank or float(self.rng.uniform(0.10, 0.22)),
            "grain": float(self.rng.uniform(20, 45)),
            "seed": self._s(),
        }

    def fabric(self):
        c = np.asarray(FABRICS[self.rng.integers(len(FABRICS))])
        if self.rng.random() < 0.5:
            return {
                "type": "stripes",
                "c1": self._jit(c),
                "c2": self._jit(c * 0.7),
                "period": float(self.rng.uniform(0.04, 0.12)),
                "angle": float(self.rng.uniform(0, np.pi)),
                "contrast": 1.5,
                "seed": self._s(),
            }
        return {
            "type": "noise",
            "c1": self._jit(c * 1.1),
            "c2": self._jit(c * 0.75),
            "scale": float(self.rng.uniform(0.05, 0.15)),
            "seed": self._s(),
        }

    def paint(self, c=None, amp=0.10):
        c = np.asarray(c if c is not None else PAINTS[self.rng.integers(len(PAINTS))])
        return {
            "type": "noise",
            "c1": self._jit(c, 0.02),
            "c2": self._jit(c * (1 - amp), 0.02),
            "scale": float(self.rng.uniform(0.15, 0.4)),
            "contrast": 2.0,
            "seed": self._s(),
        }

    def plain(self, c):
        return {"type": "plain", "c": self._jit(c, 0.03), "amp": 0.06, "seed": self._s()}

    def metal(self):
        g = float(self.rng.uniform(0.35, 0.7))
        return {
            "type": "noise",
            "c1": [g, g, g * 1.02],
            "c2": [g * 0.85] * 3,
            "scale": 0.03,
            "contrast": 1.2,
            "seed": self._s(),
        }

    def bright(self):
        c = BRIGHT[self.rng.integers(len(BRIGHT))]
        return {"type": "plain", "c": self._jit(c, 0.05), "amp": 0.1, "seed": self._s()}

    def floor(self, kind):
        if kind == "wood":
            return self.wood(along="s" if self.rng.random() < 0.5 else "t")
        if kind == "tiles":
            c = self._jit([0.80, 0.78, 0.74], 0.08)
            return {
                "type": "tiles",
                "c1": c,
                "c2": self._jit(np.asarray(c) * 0.8, 0.04),
                "size": float(self.rng.choice([0.3, 0.4, 0.5, 0.6])),
                "grout": 0.01,
                "checker": bool(self.rng.random() < 0.3),
                "cg": [0.55, 0.55, 0.52],
                "seed": self._s(),
            }
        c = np.asarray(FABRICS[self.rng.integers(len(FABRICS))]) * 0.8
        return {
            "type": "speckle",
            "c1": self._jit(c),
            "c2": self._jit(c * 0.7),
            "c3": self._jit(c * 1.4),
            "scale": 0.25,
            "dot": 0.02,
            "threshold": 0.8,
            "seed": self._s(),
        }

    def accent(self):
        r = self.rng.random()
        if r < 0.35:
            c = np.asarray(PAINTS[self.rng.integers(len(PAINTS))])
            return {
                "type": "stripes",
                "c1": self._jit(c),
                "c2": self._jit(c * 0.8),
                "period": float(self.rng.uniform(0.08, 0.2)),
                "angle": 0.0,
                "contrast": 2.0,
                "seed": self._s(),
            }
        if r < 0.65:
            return self.wood(along="t", plank=float(self.rng.uniform(0.12, 0.2)))
        c = self._jit([0.85, 0.85, 0.82], 0.06)
        return {
            "type": "tiles",
            "c1": c,
            "c2": self._jit(np.asarray(c) * 0.85, 0.03),
            "size": float(self.rng.choice([0.15, 0.2, 0.25])),
            "grout": 0.006,
            "seed": self._s(),
        }

    def poster(self, hw, hh, whiteboard=False):
        rng = self.rng
        if whiteboard:
            shapes = [
                {
                    "kind": "band",
                    "fx": float(rng.uniform(1, 4)),
                    "fy": float(rng.uniform(6, 14)),
                    "w": 0.05,
                    "c": self._jit(BRIGHT[rng.integers(4)], 0.02),
                }
                for _ in range(1)
            ]
            shapes += [
                {
                    "kind": "rect",
                    "x": float(rng.uniform(0.15, 0.85)),
                    "y": float(rng.uniform(0.15, 0.85)),
                    "w": float(rng.uniform(0.05, 0.3)),
                    "h": 0.012,
                    "c": [0.1, 0.1, 0.3],
                }
                for _ in range(6)
            ]
            return {
                "type": "poster",
                "half": [hw, hh],
                "bg": [0.95, 0.95, 0.95],
                "shapes": shapes,
                "frame": 0.02,
                "cf": [0.6, 0.6, 0.62],
                "seed": self._s(),
            }
        shapes = []
        for _ in range(int(rng.integers(3, 8))):
            k = rng.choice(["disc", "rect", "band"], p=[0.4, 0.45, 0.15])
            c = self._jit(BRIGHT[rng.integers(len(BRIGHT))], 0.08)
            if k == "disc":
                shapes.append(
                    {
                        "kind": "disc",
                        "x": float(rng.uniform(0.1, 0.9)),
                        "y": float(rng.uniform(0.1, 0.9)),
                        "r": float(rng.uniform(0.08, 0.35)),
                        "c": c,
                    }
                )
            elif k == "rect":
                shapes.append(
                    {
                        "kind": "rect",
                        "x": float(rng.uniform(0.1, 0.9)),
                        "y": float(rng.uniform(0.1, 0.9)),
                        "w": float(rng.uniform(0.1, 0.6)),
                        "h": float(rng.uniform(0.1, 0.6)),
                        "c": c,
                    }
                )
            else:
                shapes.append(
                    {
                        "kind": "band",
                        "fx": float(rng.uniform(0.5, 3)),
                        "fy": float(rng.uniform(0.5, 3)),
                        "w": float(rng.uniform(0.1, 0.3)),
                        "c": c,
                    }
                )
        return {
            "type": "poster",
            "half": [hw, hh],
            "bg": self._jit(PAINTS[rng.integers(len(PAINTS))], 0.1),
            "bg2": self._jit(BRIGHT[rng.integers(len(BRIGHT))], 0.1),
            "shapes": shapes,
            "frame": float(rng.uniform(0.015, 0.04)),
            "cf": self._jit([0.12, 0.1, 0.08], 0.05),
            "seed": self._s(),
        }


def _p(name, kind, center, size, tex, **kw) -> dict:
    d = {
        "name": name,
        "kind": kind,
        "center": [float(x) for x in center],
        "size": [float(x) for x in size],
        "yaw": 0.0,
        "tex": tex,
    }
    d.update(kw)
    return d


# ---------------------------------------------------------------- furniture (local frame)
# Each builder returns (parts, (w, d)): parts have centres relative to the footprint centre on the
# floor, the back of the piece at +y (against the wall for wall pieces), front at -y.


def _table(rng, T, w=None, d=None, h=None, leg_tex=None):
    w = w or float(rng.uniform(0.9, 1.8))
    d = d or float(rng.uniform(0.6, 1.0))
    h = h or float(rng.uniform(0.7, 0.78))
    top = T.wood()
    leg = leg_tex or (T.metal() if rng.random() < 0.5 else top)
    th, lw = 0.04, 0.05
    parts = [_p("top", "box", [0, 0, h - th / 2], [w, d, th], top, look=True)]
    for sx in (-1, 1):
        for sy in (-1, 1):
            parts.append(
                _p("leg", "box", [sx * (w / 2 - lw), sy * (d / 2 - lw), (h - th) / 2], [lw, lw, h - th], leg)
            )
    return parts, (w, d)


def _desk(rng, T):
    parts, (w, d) = _table(rng, T, w=float(rng.uniform(1.2, 1.6)), d=float(rng.uniform(0.65, 0.8)), h=0.74)
    parts.append(
        _p("drawers", "box", [w / 2 - 0.25, 0, 0.35], [0.42, d - 0.1, 0.68], T.plain([0.75, 0.75, 0.72]))
    )
    mw = float(rng.uniform(0.5, 0.7))
    parts.append(
        _p(
            "monitor",
            "box",
            [0, d / 2 - 0.2, 0.74 + 0.12 + 0.18],
            [mw, 0.03, 0.34],
            T.poster(mw / 2, 0.17),
            look=True,
        )
    )
    parts.append(
        _p("stand", "box", [0, d / 2 - 0.17, 0.74 + 0.06], [0.06, 0.04, 0.12], T.plain([0.1, 0.1, 0.1]))
    )
    parts.append(_p("keyboard", "box", [0, -0.05, 0.755], [0.44, 0.15, 0.03], T.plain([0.2, 0.2, 0.22])))
    return parts, (w, d)


def _chair(rng, T):
    s = float(rng.uniform(0.42, 0.5))
    seat = T.fabric() if rng.random() < 0.6 else T.wood()
    leg = T.metal()
    parts = [
        _p("seat", "box", [0, 0, 0.45], [s, s, 0.06], seat),
        _p("back", "box", [0, s / 2 - 0.03, 0.75], [s, 0.05, 0.55], seat),
    ]
    for sx in (-1, 1):
        for sy in (-1, 1):
            parts.append(
                _p("leg", "box", [sx * (s / 2 - 0.03), sy * (s / 2 - 0.03), 0.21], [0.035, 0.035, 0.42], leg)
            )
    return parts, (s, s)


def _shelf(rng, T):
    w = float(rng.uniform(0.8, 1.6))
    d = float(rng.uniform(0.3, 0.4))
    h = float(rng.uniform(1.4, 2.1))
    wood = T.wood(along="s")
    th = 0.03
    parts = [
        _p("side", "box", [-w / 2 + th / 2, 0, h / 2], [th, d, h], wood),
        _p("side", "box", [w / 2 - th / 2, 0, h / 2], [th, d, h], wood),
        _p("back", "box", [0, d / 2 - 0.01, h / 2], [w - 2 * th, 0.02, h], T.plain(PAINTS[0])),
    ]
    n = max(3, int(h / 0.38))
    for i in range(n + 1):
        z = th / 2 + i * (h - th) / n
        parts.append(_p("board", "box", [0, 0, z], [w - 2 * th, d - 0.02, th], wood))
        if i < n:
            x = -w / 2 + th + 0.02
            while x < w / 2 - th - 0.06 and rng.random() < 0.93:
                bw = float(rng.uniform(0.025, 0.07))
                bh = float(rng.uniform(0.18, 0.3)) * min(1.0, ((h - th) / n - 0.03) / 0.3)
                if rng.random() < 0.15:
                    x += float(rng.uniform(0.05, 0.2))
                    continue
                bd = d - float(rng.uniform(0.06, 0.12))
                parts.append(
                    _p(
                        "book",
                        "box",
                        [x + bw / 2, 0.0, z + th / 2 + bh / 2 + 0.001],
                        [bw, bd, bh],
                        T.bright(),
                        look=False,
                    )
                )
                x += bw + 0.004
    return parts, (w, d)


def _cabinet(rng, T):
    w = float(rng.uniform(0.6, 1.6))
    d = float(rng.uniform(0.4, 0.6))
    h = float(rng.uniform(0.5, 1.1))
    body = T.wood() if rng.random() < 0.6 else T.plain(PAINTS[rng.integers(len(PAINTS))])
    parts = [
        _p("body", "box", [0, 0, h / 2], [w, d, h], body, look=True),
        _p("top", "box", [0, -0.01, h + 0.015], [w + 0.04, d + 0.04, 0.03], T.wood()),
    ]
    nd = max(1, int(round(w / 0.45)))
    for i in range(nd):
        x = -w / 2 + (i + 0.5) * w / nd
        parts.append(
            _p("handle", "box", [x, -d / 2 - 0.01, h * 0.75], [0.1, 0.02, 0.02], T.metal(), look=False)
        )
    if rng.random() < 0.5:  # something on top
        if rng.random() < 0.5:
            r = float(rng.uniform(0.08, 0.14))
            parts.append(_p("vase", "cylinder", [w / 4, 0, h + 0.03 + 0.15], [2 * r, 2 * r, 0.3], T.bright()))
        else:
            tw = min(w * 0.8, 1.0)
            parts.append(
                _p("tv", "box", [0, 0.05, h + 0.03 + 0.32], [tw, 0.05, 0.6], T.poster(tw / 2, 0.3), look=True)
            )
    return parts, (w + 0.04, d + 0.04)


def _wardrobe(rng, T):
    w = float(rng.uniform(0.9, 1.6))
    d = 0.6
    h = float(rng.uniform(1.9, 2.2))
    body = T.wood(along="t")
    parts = [_p("body", "box", [0, 0, h / 2], [w, d, h], body, look=True)]
    for sx in (-1, 1):
        parts.append(
            _p("handle", "box", [sx * 0.05, -d / 2 - 0.01, 1.1], [0.02, 0.02, 0.3], T.metal(), look=False)
        )
    return parts, (w, d)


def _sofa(rng, T):
    w = float(rng.uniform(1.6, 2.4))
    d = float(rng.uniform(0.85, 1.0))
    f = T.fabric()
    f2 = T.fabric()
    parts = [
        _p("base", "box", [0, 0, 0.22], [w, d, 0.44], f, look=True),
        _p("back", "box", [0, d / 2 - 0.1, 0.62], [w, 0.2, 0.4], f),
        _p("arm", "box", [-w / 2 + 0.1, -0.05, 0.56], [0.2, d - 0.1, 0.24], f),
        _p("arm", "box", [w / 2 - 0.1, -0.05, 0.56], [0.2, d - 0.1, 0.24], f),
    ]
    for _i in range(int(rng.integers(1, 4))):
        x = float(rng.uniform(-w / 2 + 0.4, w / 2 - 0.4))
        parts.append(_p("cushion", "box", [x, d / 2 - 0.28, 0.62], [0.4, 0.12, 0.36], f2, look=False))
    return parts, (w, d)


def _bed(rng, T):
    w = float(rng.uniform(1.4, 1.8))
    l = float(rng.uniform(1.9, 2.1))
    frame = T.wood()
    parts = [
        _p("frame", "box", [0, 0, 0.17], [w, l, 0.34], frame, look=True),
        _p("mattress", "box", [0, -0.03, 0.44], [w - 0.06, l - 0.1, 0.2], T.fabric()),
        _p("headboard", "box", [0, l / 2 - 0.03, 0.7], [w, 0.06, 1.0], frame),
    ]
    for sx in (-1, 1):
        parts.append(
            _p(
                "pillow",
                "box",
                [sx * w / 4, l / 2 - 0.3, 0.6],
                [w / 2 - 0.12, 0.35, 0.12],
                T.fabric(),
                look=False,
            )
        )
    return parts, (w, l)


def _plant(rng, T):
    r = float(rng.uniform(0.14, 0.22))
    ph = float(rng.uniform(0.3, 0.5))
    fr = float(rng.uniform(0.25, 0.4))
    green = T.paint(c=[0.25, 0.5, 0.2], amp=0.45)
    green["scale"] = 0.04
    green["contrast"] = 3.0
    parts = [
        _p("pot", "cylinder", [0, 0, ph / 2], [2 * r, 2 * r, ph], T.bright()),
        _p("foliage", "sphere", [0, 0, ph + fr * 0.85], [2 * fr] * 3, green, look=True),
    ]
    return parts, (max(2 * r, 2 * fr), max(2 * r, 2 * fr))


def _lamp(rng, T):
    h = float(rng.uniform(1.4, 1.8))
    sr = float(rng.uniform(0.16, 0.24))
    parts = [
        _p("base", "cylinder", [0, 0, 0.015], [0.3, 0.3, 0.03], T.metal()),
        _p("pole", "cylinder", [0, 0, (h - 0.03) / 2 + 0.03], [0.03, 0.03, h - 0.03], T.metal()),
        _p("shade", "cylinder", [0, 0, h + 0.12], [2 * sr, 2 * sr, 0.26], T.fabric(), look=True),
    ]
    return parts, (max(0.3, 2 * sr), max(0.3, 2 * sr))


def _pouf(rng, T):
    r = float(rng.uniform(0.2, 0.3))
    h = float(rng.uniform(0.35, 0.45))
    if rng.random() < 0.5:
        return [_p("pouf", "cylinder", [0, 0, h / 2], [2 * r, 2 * r, h], T.fabric(), look=True)], (
            2 * r,
            2 * r,
        )
    return [_p("ball", "sphere", [0, 0, r], [2 * r] * 3, T.fabric(), look=True)], (2 * r, 2 * r)


def _crates(rng, T):
    parts = []
    z = 0.0
    w0 = float(rng.uniform(0.4, 0.6))
    for i in range(int(rng.integers(1, 4))):
        s = w0 * (1 - 0.15 * i)
        h = float(rng.uniform(0.25, 0.45))
        parts.append(
            _p(
                "crate",
                "box",
                [float(rng.uniform(-0.03, 0.03)), 0, z + h / 2],
                [s, s * 0.9, h],
                T.wood() if rng.random() < 0.6 else T.fabric(),
                look=True,
            )
        )
        z += h
    return parts, (w0, w0)


def _coffee_table(rng, T):
    if rng.random() < 0.5:
        r = float(rng.uniform(0.3, 0.45))
        parts = [
            _p("top", "cylinder", [0, 0, 0.42], [2 * r, 2 * r, 0.04], T.wood(), look=True),
            _p("stem", "cylinder", [0, 0, 0.2], [0.08, 0.08, 0.4], T.metal()),
        ]
        return parts, (2 * r, 2 * r)
    return _table(rng, T, w=float(rng.uniform(0.8, 1.2)), d=float(rng.uniform(0.5, 0.7)), h=0.45)


def _dining(rng, T):
    parts, (w, d) = _table(rng, T, w=float(rng.uniform(1.4, 1.9)), d=float(rng.uniform(0.8, 1.0)), h=0.75)
    cp, _ = _chair(rng, T)
    n = int(rng.integers(2, 4))
    xs = np.linspace(-w / 2 + 0.35, w / 2 - 0.35, n)
    for x in xs:
        for side in (-1, 1):  # chairs face the table: their back (+y local) points away from it
            for q in cp:
                c0, c1, c2 = q["center"]
                parts.append(
                    dict(
                        q,
                        center=[float(x + side * c0), float(side * (d / 2 + 0.12 + c1)), float(c2)],
                        yaw=0.0 if side > 0 else float(np.pi),
                    )
                )
    return parts, (w, d + 0.75)


BUILDERS = {
    "table": (_table, "free"),
    "desk": (_desk, "wall"),
    "chair": (_chair, "free"),
    "shelf": (_shelf, "wall"),
    "cabinet": (_cabinet, "wall"),
    "wardrobe": (_wardrobe, "wall"),
    "sofa": (_sofa, "wall"),
    "bed": (_bed, "wall"),
    "plant": (_plant, "corner"),
    "lamp": (_lamp, "corner"),
    "pouf": (_pouf, "free"),
    "crates": (_crates, "corner"),
    "coffee_table": (_coffee_table, "free"),
    "dining": (_dining, "free"),
}

# style -> (required first, then weighted extras)
CATALOGUE: dict[str, tuple[list[str], dict[str, float]]] = {
    "living": (
        ["sofa", "coffee_table", "shelf"],
        {"cabinet": 2, "plant": 2, "lamp": 1.5, "pouf": 1.5, "chair": 1, "crates": 1, "shelf": 0.7},
    ),
    "bedroom": (
        ["bed", "wardrobe"],
        {"cabinet": 2, "plant": 1.5, "lamp": 1.5, "chair": 1, "pouf": 1, "shelf": 1, "crates": 0.7},
    ),
    "dining": (
        ["dining", "cabinet", "shelf"],
        {"plant": 2, "lamp": 1.5, "cabinet": 1.5, "sofa": 0.7, "pouf": 1, "crates": 1, "shelf": 0.8},
    ),
    "office": (
        ["desk", "desk", "shelf"],
        {"desk": 2, "chair": 2.5, "cabinet": 1.5, "plant": 1.5, "shelf": 1, "crates": 1, "lamp": 0.5},
    ),
    "meeting": (
        ["dining", "cabinet"],
        {"chair": 1.5, "plant": 2, "shelf": 1, "cabinet": 1, "lamp": 0.7, "crates": 0.7},
    ),
    "lounge": (["sofa", "coffee_table"], {"plant": 2, "pouf": 2, "lamp": 1.5, "shelf": 1, "cabinet": 1}),
}


def _aabb(cx, cy, w, d, yaw):
    c, s = abs(np.cos(yaw)), abs(np.sin(yaw))
    hx, hy = (w * c + d * s) / 2, (w * s + d * c) / 2
    return (cx - hx, cx + hx, cy - hy, cy + hy)


def _overlap(a, b, gap):
    return not (a[1] + gap <= b[0] or b[1] + gap <= a[0] or a[3] + gap <= b[2] or b[3] + gap <= a[2])


def _place(rng, where, w, d, W, D, placed, gap):
    """Try to place a (w, d) footprint; return (cx, cy, yaw, aabb) or None."""
    for _ in range(80):
        if where in ("wall", "corner"):
            wall = int(rng.integers(4))
            yaw = [np.pi, 0.0, np.pi / 2, -np.pi / 2][wall]  # back (+y local) towards -y, +y, -x, +x
            along = W if wall < 2 else D
            half_len = w / 2
            if along / 2 - half_len - 0.05 <= 0:
                continue
            if where == "corner":
                pos = float(rng.choice([-1, 1]) * (along / 2 - half_len - 0.08))
            else:
                pos = float(rng.uniform(-along / 2 + half_len + 0.05, along / 2 - half_len - 0.05))
            off = d / 2 + 0.03
            if wall == 0:
                cx, cy = pos, -D / 2 + off
            elif wall == 1:
                cx, cy = pos, D / 2 - off
            elif wall == 2:
                cx, cy = -W / 2 + off, pos
            else:
                cx, cy = W / 2 - off, pos
        else:
            yaw = float(rng.choice([0.0, np.pi / 2, rng.uniform(-np.pi, np.pi)], p=[0.4, 0.4, 0.2]))
            cx = float(rng.uniform(-W / 2 + 0.8, W / 2 - 0.8))
            cy = float(rng.uniform(-D / 2 + 0.8, D / 2 - 0.8))
        box = _aabb(cx, cy, w, d, yaw)
        if box[0] < -W / 2 + 0.01 or box[1] > W / 2 - 0.01 or box[2] < -D / 2 + 0.01 or box[3] > D / 2 - 0.01:
            continue
        if any(_overlap(box, b, gap) for b in placed):
            continue
        return cx, cy, yaw, box
    return None


def _posters(rng, T, W, D, H, n, office):
    out = []
    used: dict[int, list] = {0: [], 1: [], 2: [], 3: []}
    for i in range(n):
        wb = office and i == 0
        pw = float(rng.uniform(1.2, 1.8)) if wb else float(rng.uniform(0.4, 1.1))
        ph = float(rng.uniform(0.8, 1.1)) if wb else float(rng.uniform(0.35, 0.9))
        for _ in range(30):
            wall = int(rng.integers(4))
            along = W if wall < 2 else D
            if along - 0.4 < pw:
                continue
            pos = float(rng.uniform(-along / 2 + pw / 2 + 0.2, along / 2 - pw / 2 - 0.2))
            if any(abs(pos - q) < (pw + qw) / 2 + 0.15 for q, qw in used[wall]):
                continue
            used[wall].append((pos, pw))
            zc = float(rng.uniform(max(1.2, ph / 2 + 0.9), min(H - ph / 2 - 0.25, 1.9)))
            th = 0.02
            yaw = [np.pi, 0.0, np.pi / 2, -np.pi / 2][wall]
            off = th / 2
            if wall == 0:
                c = [pos, -D / 2 + off, zc]
            elif wall == 1:
                c = [pos, D / 2 - off, zc]
            elif wall == 2:
                c = [-W / 2 + off, pos, zc]
            else:
                c = [W / 2 - off, pos, zc]
            # the front face of a yawed box is local -y (part 2): s = local x, t = local z
            tex = T.poster(pw / 2, ph / 2, whiteboard=wb)
            out.append(
                _p("whiteboard" if wb else "picture", "box", c, [pw, th, ph], tex, look=True, yaw=float(yaw))
            )
            break
    return out


def room_shell(size, faces: list[dict]) -> dict:
    """The room box primitive (inward-facing) of size [W, D, H] with 6 face textures
    (-x, +x, -y, +y walls, floor, ceiling)."""
    W, D, H = size
    return _p("room", "room", [0.0, 0.0, H / 2], [W, D, H], None, faces=faces)


def bare_spec(size=(4.0, 3.0, 2.5), seed: int = 0) -> dict:
    """A box room without furniture: textured walls, floor and ceiling (for exact-depth tests)."""
    T = _Tex(np.random.default_rng(seed))
    faces = [T.paint(amp=0.3), T.accent(), T.paint(amp=0.3), T.accent(), T.floor("tiles"), T.paint(amp=0.2)]
    return {
        "preset": BARE,
        "room": [float(x) for x in size],
        "primitives": [room_shell(size, faces)],
        "objects": [],
    }


def build_spec(name: str, seed: int = 0) -> dict:
    """The scene dict of preset ``name`` for ``seed`` (see :mod:`.scene` for the format)."""
    if name == BARE:
        return bare_spec(seed=seed)
    par = PRESET_PARAMS[name]
    rng = np.random.default_rng(_seed_for(name, seed))
    T = _Tex(rng)
    W0, D0, H0 = par["size"]
    W = round(float(np.clip(W0 + rng.uniform(-0.3, 0.3), 4.0, 8.0)), 3)
    D = round(float(np.clip(D0 + rng.uniform(-0.3, 0.3), 4.0, 8.0)), 3)
    H = round(float(np.clip(H0 + rng.uniform(-0.1, 0.1), 2.5, 3.0)), 3)
    paint = PAINTS[rng.integers(len(PAINTS))]
    walls = [T.paint(paint) for _ in range(4)]
    walls[int(rng.integers(4))] = T.accent()
    ceiling = T.plain([0.93, 0.93, 0.91])
    prims = [room_shell([W, D, H], walls + [T.floor(par["floor"]), ceiling])]
    required, extras = CATALOGUE[par["style"]]
    n_obj = int(rng.integers(par["objects"][0], par["objects"][1] + 1))
    names = list(required)
    ex_names = list(extras)
    wts = np.asarray([extras[k] for k in ex_names])
    while len(names) < n_obj:
        names.append(ex_names[rng.choice(len(ex_names), p=wts / wts.sum())])
    placed: list[tuple] = []
    objects = []
    area = 0.0
    small = ["plant", "pouf", "crates", "lamp"]
    for i in range(len(names) + 30):
        if i < len(names):
            obj_name = names[i]
        elif len(objects) < MIN_OBJECTS:  # a crowded room: add small pieces until there are 5
            obj_name = small[int(rng.integers(len(small)))]
        else:
            break
        builder, where = BUILDERS[obj_name]
        parts, (w, d) = builder(rng, T)
        if area + w * d > 0.38 * W * D:
            continue
        spot = _place(rng, where, w, d, W, D, placed, 0.12 if where != "free" else 0.45)
        if spot is None:
            continue
        cx, cy, yaw, box = spot
        placed.append(box)
        area += w * d
        R = np.array([[np.cos(yaw), -np.sin(yaw)], [np.sin(yaw), np.cos(yaw)]])
        k = len(objects)
        for q in parts:
            c = np.asarray(q["center"], dtype=np.float64)
            xy = R @ c[:2] + [cx, cy]
            prims.append(
                dict(
                    q,
                    name=f"{obj_name}{k}.{q['name']}",
                    center=[float(xy[0]), float(xy[1]), float(c[2])],
                    yaw=float(q.get("yaw", 0.0) + yaw),
                )
            )
        objects.append(
            {"name": f"{obj_name}{k}", "kind": obj_name, "aabb": [float(v) for v in box], "yaw": float(yaw)}
        )
    if rng.random() < 0.6:  # a rug under the free-standing pieces
        rw, rd = float(rng.uniform(1.4, min(2.6, W - 1.5))), float(rng.uniform(1.0, min(2.0, D - 1.5)))
        prims.append(
            _p(
                "rug",
                "box",
                [float(rng.uniform(-0.3, 0.3)), float(rng.uniform(-0.3, 0.3)), 0.006],
                [rw, rd, 0.012],
                T.floor("carpet") if rng.random() < 0.5 else T.fabric(),
                look=False,
            )
        )
    office = par["style"] in ("office", "meeting")
    prims += _posters(rng, T, W, D, H, int(rng.integers(2, 6)), office)
    return {"preset": name, "room": [W, D, H], "primitives": prims, "objects": objects}
