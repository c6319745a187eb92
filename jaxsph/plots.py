"""Figures of a run: fields (the paper's Fig. 5), velocity profile against a reference (Fig. 7),
du/dz (Fig. 9) and the shear stress against tau_0 (1 - z/H) (Fig. 15)."""

from __future__ import annotations

import sys

import matplotlib

if "ipykernel" not in sys.modules:  # (a notebook keeps its inline backend, so figures show)
    matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from jaxsph import diagnostics  # noqa: E402
from jaxsph.datum import Datum  # noqa: E402
from jaxsph.state import FLUID, GRAVITY  # noqa: E402


def _member(a, i, batched):
    return np.asarray(a)[i] if batched else np.asarray(a)


def run_figures(res: dict, prefix: str) -> list[str]:
    """Writes PREFIX_fields.png and PREFIX_profiles.png; returns their paths."""
    scene, prof, summaries = res["scene"], res["profiles"], res["summaries"]
    batched = len(summaries) > 1
    st = res["result"].state
    c0 = scene.cfg.sound_speed
    paths = []

    # fields of the first channel
    pos = _member(st.pos, 0, batched)
    vel = _member(st.vel, 0, batched)
    rho = _member(st.rho, 0, batched)
    tags = res["result"].tags
    kind = _member(tags.kind, 0, batched)
    act = _member(tags.active, 0, batched)
    fl = (kind == FLUID) & act
    fig, axes = plt.subplots(2, 1, figsize=(9, 5), sharex=True)
    for ax, val, lab in ((axes[0], vel[:, 0], "u [m/s]"),
                         (axes[1], c0**2 * (rho - 1000.0), "P [Pa]")):
        sc = ax.scatter(pos[act, 0], pos[act, 1], c=np.where(fl[act], val[act], np.nan), s=4,
                        cmap="viridis")
        ax.scatter(pos[act & ~fl, 0], pos[act & ~fl, 1], c="0.5", s=4)
        fig.colorbar(sc, ax=ax, label=lab)
        ax.set_ylabel("z [m]")
        ax.set_aspect("equal")
    axes[1].set_xlabel("x [m]")
    axes[0].set_title(f"{summaries[0]['test_id'] or 'channel'}: final velocity and pressure")
    p = f"{prefix}_fields.png"
    fig.savefig(p, dpi=120, bbox_inches="tight")
    plt.close(fig)
    paths.append(p)

    # profiles: u, du/dz, shear stress, normalised so that several channels share axes; z is
    # measured from each channel's datum (the crests, by default) in units of its stated H
    fig, axes = plt.subplots(1, 3, figsize=(12, 4.5), sharey=True)
    datums = set()
    for i, s in enumerate(summaries):
        datum = Datum(s["datum"], s["datum_offset"])
        datums.add(datum)
        z = _member(prof["z"], i, batched) - float(datum.shift(s["rd"]))
        h = s["depth"]
        u_star = np.sqrt(GRAVITY * h * s["slope"])
        lab = s["test_id"] or "channel"
        (line,) = axes[0].plot(_member(prof["u"], i, batched) / u_star, z / h, "o-", ms=3,
                               label=f"{lab} SPH")
        if s["U_data"] is not None:
            ks = diagnostics.log_law_reconstruction(depth=h, u_star=u_star,
                                                    bulk_velocity=s["U_data"])
            zz = np.linspace(0.02, 1, 100) * h
            axes[0].plot(np.maximum(diagnostics.log_law(zz, u_star, ks), 0) / u_star, zz / h,
                         "--", color=line.get_color(), lw=1,
                         label=f"{lab} log law (reconstruction from U)")
        axes[1].plot(_member(prof["dudz"], i, batched) * h / u_star, z / h, "o-", ms=3,
                     color=line.get_color())
        axes[2].plot(_member(prof["tau_xz"], i, batched) / u_star**2, z / h, "o-", ms=3,
                     color=line.get_color(), label=f"{lab} SPS stress")
    zmin = min(0.0, *(-float(Datum(s["datum"], s["datum_offset"]).shift(s["rd"])) / s["depth"]
                      for s in summaries))
    axes[2].plot([1 - zmin, 0], [zmin, 1], "k--", lw=1, label=r"$\tau_0 (1 - z/H)$")
    axes[0].set_xlabel(r"$u / u_*$")
    axes[1].set_xlabel(r"$(du/dz)\, H / u_*$")
    axes[2].set_xlabel(r"$\tau_{xz} / (\rho u_*^2)$")
    axes[0].set_ylabel(" / ".join(sorted({d.axis_label() for d in datums})) + " / H")
    if any(d.crest for d in datums):
        for ax in axes:
            ax.axhline(0.0, color="0.6", lw=0.8, ls=":")  # the datum (crests)
    fig.suptitle("; ".join(sorted(d.describe() for d in datums)), fontsize=8)
    axes[0].legend(fontsize=7)
    axes[2].legend(fontsize=7)
    for ax in axes:
        ax.grid(alpha=0.3)
    p = f"{prefix}_profiles.png"
    fig.savefig(p, dpi=120, bbox_inches="tight")
    plt.close(fig)
    paths.append(p)
    return paths
