"""What a reader sees on the figures of results.db.example: each panel's significance note is the
claims table's own number, crowded panels draw BCPO, DR and the best rival bold, a panel names the
methods it draws when it draws fewer than the legend lists, Fig. 5's shadings take no method's colour,
Fig. 6's legend draws its lines as the panels do, and Fig. 7 is zoomed to its data."""

from __future__ import annotations

from pathlib import Path

import matplotlib.colors as mcolors
import numpy as np
import pytest

from bcpo_cli.reports import bundle, claims, figures, plots
from bcpo_cli.reports.data import Selection, algo_label, env_label
from bcpo_cli.store import ResultStore

EXAMPLE = Path(__file__).resolve().parents[1] / "results.db.example"


@pytest.fixture(scope="module")
def example():
    store = ResultStore(f"sqlite:///{EXAMPLE}", migrate=False)
    yield store
    store.close()


@pytest.fixture(scope="module")
def claim_table(example):
    return claims.claims(example)


def _panels(fig) -> dict[str, object]:
    """Visible panels by task, keyed by the task's label at the head of the title."""
    out = {}
    for ax in fig.axes:
        if ax.get_visible() and ax.get_title():
            out[ax.get_title().split(" (")[0].split("\n")[0]] = ax
    return out


def test_se_coverage_known_answers():
    """± 1 SE of a mean of n seeds as a t-interval: exactly 1/2 at 2 seeds (t with 1 dof is Cauchy),
    1/sqrt(3) at 3, and the normal's 68.27 % as n grows."""
    assert figures.se_coverage(2) == pytest.approx(0.5)
    assert figures.se_coverage(3) == pytest.approx(1 / np.sqrt(3))
    assert figures.se_coverage(10_000) == pytest.approx(0.6827, abs=1e-3)
    assert np.isnan(figures.se_coverage(1))


def test_panel_notes_are_the_claims_tables_numbers(example, claim_table):
    """Fig. 4's note per task is the bcpo-ahead-of-dr row, Fig. 5's the bcpo-graceful-stress row:
    value, CI and verdict; the rival is the summary's best rival."""
    summary = claims.summary(example)
    for split, claim in (("test", "bcpo-ahead-of-dr"), ("stress", "bcpo-graceful-stress")):
        notes = claims.panel_notes(example, split)
        assert len(notes) == 6
        for r in notes.itertuples():
            row = claim_table[(claim_table.claim == claim) & (claim_table.env == r.env)].iloc[0]
            assert r.verdict == row.verdict, (split, r.env)
            assert claims._fmt(row.value, row.lo, row.hi) in r.text, (split, r.env, r.text)
            assert r.text.endswith(claims.VERDICT_MARK[row.verdict])
            assert r.rival == summary[summary.env == r.env].rival.iloc[0]


def test_train_note_compares_the_training_return(example):
    """Fig. 8's note is P(BCPO > DR) on the training-context return, not the test return's."""
    test = claims.panel_notes(example, "test").set_index("env").text
    train = claims.panel_notes(example, "train").set_index("env").text
    assert all(t.startswith("P(BCPO > DR)") for t in train)
    assert (test != train).any()


@pytest.fixture(scope="module")
def fig4(example):
    return bundle.figure(example, "eval-curves", Selection())[0]


def test_fig4_panels_carry_their_note_and_say_what_the_band_is(example, fig4):
    notes = claims.panel_notes(example, "test").set_index("env").text
    panels = _panels(fig4)
    for env, text in notes.items():
        assert text in panels[env_label(env)].get_title()
    title = fig4._suptitle.get_text().replace("\n", " ")
    assert "≈ 50/58/63 % intervals at 2/3/5 seeds" in title
    assert "✓ holds" in title


def test_a_crowded_panel_draws_bcpo_dr_and_the_best_rival_bold(example, fig4):
    """CartPole draws 9 methods: BCPO, DR and PEARL (the best rival there) at full weight, the six
    others faint; Cheetah draws two, both at full weight."""
    rival = claims.panel_notes(example, "test").set_index("env").rival["cartpole"]
    lines = {ln.get_label(): ln for ln in _panels(fig4)["CartPole"].get_lines()
             if not ln.get_label().startswith("_")}
    assert len(lines) == 9
    bold = {lab for lab, ln in lines.items() if ln.get_linewidth() >= 1.0 and (ln.get_alpha() or 1) == 1}
    assert bold == {algo_label("bcpo"), algo_label("dr"), algo_label(rival)}
    cheetah = [ln for ln in _panels(fig4)["Cheetah"].get_lines() if not ln.get_label().startswith("_")]
    assert all(ln.get_linewidth() >= 1.0 for ln in cheetah)


def test_a_panel_drawing_fewer_methods_than_the_legend_names_them(fig4):
    panels = _panels(fig4)
    assert "BCPO, DR only" in panels["Cheetah"].get_title()
    assert "only" not in panels["CartPole"].get_title()
    legend = [t.get_text() for t in fig4.legends[0].get_texts()]
    assert len(legend) == 9


def test_fig5_shades_take_no_methods_colour_and_ticks_stand_at_the_sets_ends(example):
    fig = bundle.figure(example, "stress", Selection())[0]
    ax = _panels(fig)["Hopper"]
    for patch in ax.patches:
        face = mcolors.to_rgba(patch.get_facecolor())
        if face[3] > 0 and patch.get_hatch() is None:  # a filled shading must be grey
            assert face[0] == pytest.approx(face[1]) == pytest.approx(face[2]), face
    assert any(p.get_hatch() for p in ax.patches)  # the OOD regime, hatched
    assert list(ax.get_xticks()) == [0.1, 0.75, 2.0, 5.0]
    assert "retention" in ax.get_title()


def test_stress_ticks_keep_nominal_where_it_stands_clear():
    assert plots.stress_ticks((0.75, 2.0), (0.1, 5.0)) == [0.1, 0.75, 2.0, 5.0]
    assert plots.stress_ticks((1.5, 2.0), (0.1, 5.0)) == [0.1, 1.0, 1.5, 2.0, 5.0]


def _dashes(line) -> tuple:
    """A line's dash pattern (offset, on-off sequence) as drawn, before scaling by its width."""
    offset, seq = line._unscaled_dash_pattern
    return offset, tuple(seq) if seq is not None else None


def test_fig6_legend_draws_each_schedule_as_its_panels_do(example):
    fig = bundle.figure(example, "beta", Selection())[0]
    drawn = {}
    for ax in fig.axes[1:]:
        for ln in ax.get_lines():
            if not ln.get_label().startswith("_"):
                drawn[ln.get_label()] = ln
    handles = fig.legends[0].legend_handles
    labels = [t.get_text() for t in fig.legends[0].get_texts()]
    assert set(labels) == set(drawn)
    for h, lab in zip(handles, labels, strict=True):
        ln = drawn[lab]
        assert (_dashes(h), h.get_color(), h.get_linewidth()) == (
            _dashes(ln), ln.get_color(), ln.get_linewidth()), lab
    # every schedule its own dashes, so none is told apart by a pale tint alone
    assert len({_dashes(drawn[lab]) for lab in labels}) == len(labels)


def _patch_extent(patches) -> tuple[tuple[float, float], tuple[float, float]]:
    """The bounding box of rotated ellipses: half-widths sqrt((a cos t)^2 + (b sin t)^2) and
    sqrt((a sin t)^2 + (b cos t)^2) about each centre."""
    lo, hi = np.full(2, np.inf), np.full(2, -np.inf)
    for e in patches:
        a, b, t = e.width / 2, e.height / 2, np.radians(e.angle)
        half = np.array([np.hypot(a * np.cos(t), b * np.sin(t)), np.hypot(a * np.sin(t), b * np.cos(t))])
        lo, hi = np.minimum(lo, np.array(e.center) - half), np.maximum(hi, np.array(e.center) + half)
    return (lo[0], hi[0]), (lo[1], hi[1])


def test_fig7_is_zoomed_to_its_data_and_names_the_warm_up(example):
    """Each panel's limits are its own ellipses' extent plus 8 %, not a span shared with the widest
    neighbour (it was ± 17 around data within ± 5)."""
    fig = bundle.figure(example, "embedding", Selection())[0]
    assert "warm-up" in fig._suptitle.get_text()
    panels = [a for a in fig.axes if a.get_visible()]
    assert len(panels) >= 2
    for ax in panels:
        (x0, x1), (y0, y1) = _patch_extent(ax.patches)
        px, py = 0.08 * (x1 - x0), 0.08 * (y1 - y0)
        assert ax.get_xlim() == pytest.approx((x0 - px, x1 + px), rel=1e-6, abs=1e-6)
        assert ax.get_ylim() == pytest.approx((y0 - py, y1 + py), rel=1e-6, abs=1e-6)


def test_ellipse_extent_known_answer():
    r = np.sqrt(5.991)
    (x0, x1), (y0, y1) = plots.ellipse_extent([(np.array([1.0, 2.0]), np.diag([4.0, 1.0]))], margin=0.0)
    assert (x0, x1) == pytest.approx((1 - 2 * r, 1 + 2 * r))
    assert (y0, y1) == pytest.approx((2 - r, 2 + r))
