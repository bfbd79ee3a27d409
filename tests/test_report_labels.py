"""The report's legend names the switch of the config as it ran, not the sweep's value."""

from flexrl_core.studies.report import learning_curve_figure, render_markdown


def _summary(switch_label: str, scaled_switch: int) -> dict:
    curve = {"mean": [1.0, 2.0], "low": [0.5, 1.5], "high": [1.5, 2.5]}
    variant = {
        "name": "flexible-switch=50",
        "label": switch_label,
        "evaluations": 2,
        "episodes": [9, 19],
        "curve": curve,
        "switches": [scaled_switch],
        "components": ["tip"],
    }
    normal = {**variant, "name": "normal", "label": "normal DDPG", "switches": []}
    stages = [{"start_episode": 0}, {"start_episode": scaled_switch}]
    return {
        "study_id": "s",
        "figure": "Fig. 8",
        "title": "t",
        "scale": "medium",
        "claims": [],
        "variants": [variant, normal],
        "configs": {"flexible-switch=50": {"curriculum": stages}, "normal": {}},
    }


def test_the_legend_takes_the_switch_from_the_scaled_config():
    summary = _summary("flexible DDPG, switch 50", 40)
    names = [t.name for t in learning_curve_figure(summary).data if t.showlegend]
    assert names == ["flexible DDPG, switch 40", "normal DDPG"]
    md = render_markdown(summary)
    assert "flexible DDPG, switch 40" in md and "switch 50" not in md
    assert summary["variants"][0]["label"] == "flexible DDPG, switch 50"  # input untouched


def test_a_label_already_right_or_without_a_switch_is_kept():
    summary = _summary("flexible DDPG, switch 80", 80)
    names = [t.name for t in learning_curve_figure(summary).data if t.showlegend]
    assert names == ["flexible DDPG, switch 80", "normal DDPG"]


def test_a_sweep_member_without_a_label_is_named_with_the_scaled_switch():
    summary = _summary("flexible-switch=50", 40)
    names = [t.name for t in learning_curve_figure(summary).data if t.showlegend]
    assert names == ["flexible, switch 40", "normal DDPG"]


def test_switch_labels_stack_and_one_shared_switch_is_labelled_once():
    """Two curricula switching 20 episodes apart (the Reacher search's held-out report,
    30 and 50) wrote their labels over each other: each switch's label sits below the
    previous one's; variants sharing a switch share one label; a label right of the
    curve's middle reads leftwards from its line."""
    summary = _summary("flexible DDPG, switch 12", 12)  # evaluations after 10 and 20
    a, normal = summary["variants"]
    b = {**a, "name": "other", "label": "other, switch 18", "switches": [18]}
    c = {**a, "name": "third", "label": "third, switch 18", "switches": [18]}
    summary["variants"] = [a, b, c, normal]
    summary["configs"] = {"flexible-switch=50": {}, "other": {}, "third": {}, "normal": {}}
    notes = learning_curve_figure(summary).layout.annotations
    assert [n.x for n in notes] == [12, 18]
    assert notes[0].y > notes[1].y  # stacked: the later switch's label below
    assert [n.xanchor for n in notes] == ["left", "right"]  # the middle is 15
    assert "after episode 12" in notes[0].text and "other, switch 18; third" in notes[1].text


def test_the_summary_itself_carries_the_scaled_label():
    # what the dashboard's Studies tab reads: summarize's own output, not only the report
    from flexrl_core.studies.analysis import relabel

    summary = relabel(_summary("flexible-switch=50", 40))
    assert [v["label"] for v in summary["variants"]] == ["flexible, switch 40", "normal DDPG"]
    assert relabel(summary) == summary  # applying it twice changes nothing


def test_the_method_says_how_each_variant_was_evaluated() -> None:
    """Chapter 2's figures evaluate the ε-greedy policy from rest; the thesis's Figs. 7 and 8
    the deterministic policy from randomised starts. The report says which, per variant."""
    from flexrl_core import preset
    from flexrl_core.studies.report import _evaluation_text

    dqn = preset("pendulum-dqn").model_dump(mode="json")
    reacher = preset("reacher-ddpg").with_overrides(eval_interval=5).model_dump(mode="json")
    text = _evaluation_text({"configs": {"dqn": dqn, "normal": reacher}})
    assert "dqn: the behaviour policy" in text and "from the task's rest start" in text
    assert "normal: the deterministic policy, 10 randomised starts, every 5 episodes" in text
    assert _evaluation_text({"configs": {"normal": reacher}}).startswith(
        "Evaluation: the deterministic policy"
    )


def test_the_plots_count_episodes_from_1_and_the_switch_line_sits_at_the_switch():
    """Episode N is the policy after N training episodes, as on the dashboard: evaluations
    stored at 0-based 9 and 19 are drawn at 10 and 20, and a stage starting after 10
    episodes has its line at 10, labelled so (it sat at 9.5, on an axis of 9 and 19)."""
    from flexrl_core.studies.report import component_figure

    summary = _summary("flexible DDPG, switch 10", 10)
    summary["variants"][0].update(final_episode=19, episodes_to_80=9)
    fig = learning_curve_figure(summary)
    curves = [t for t in fig.data if t.showlegend]
    assert [list(t.x) for t in curves] == [[10, 20], [10, 20]]
    (line,) = fig.layout.shapes  # normal DDPG has no switch
    assert line.x0 == line.x1 == 10
    (note,) = fig.layout.annotations
    assert note.text == "flexible DDPG, switch 10: stage switch after episode 10"
    assert fig.layout.xaxis.title.text == "training episodes completed"
    two = {"mean": [1.0, 2.0], "low": [0.5, 1.5], "high": [1.5, 2.5]}
    for v in summary["variants"]:
        v.update(components=["cart1", "cart2"], component_curves={"cart1": two, "cart2": two})
    panels = component_figure(summary)
    assert panels is not None
    assert {tuple(t.x) for t in panels.data if t.mode == "lines+markers"} == {(10, 20)}
    assert {s.x0 for s in panels.layout.shapes} == {10}
    assert [a.text for a in panels.layout.annotations if "switch" in a.text] == ["switch 10"]
    row = next(r for r in render_markdown(summary).splitlines() if r.startswith("| flexible"))
    assert "| 20 |" in row and "| 10 |" in row  # last evaluation, episodes to 80%


def test_variants_that_switch_at_the_same_episode_share_one_labelled_line():
    """fig5-3 and fig7-1 switch both critics at one episode: one line, one label naming
    both (two labels were drawn over one another), in grey; a lone switch keeps its
    variant's colour."""
    summary = _summary("single-column critic", 10)
    multi = {**summary["variants"][0], "name": "multi", "label": "multi-column critic"}
    summary["variants"][1] = multi
    summary["configs"]["multi"] = summary["configs"]["flexible-switch=50"]
    fig = learning_curve_figure(summary)
    (line,) = fig.layout.shapes
    assert line.x0 == 10 and line.line.color == "#666666"
    (note,) = fig.layout.annotations
    assert note.text == "single-column critic; multi-column critic: stage switch after episode 10"
    multi["switches"] = [20]  # apart: a line and a label each, in their own colours
    fig = learning_curve_figure(summary)
    assert sorted(s.x0 for s in fig.layout.shapes) == [10, 20]
    assert len({s.line.color for s in fig.layout.shapes}) == 2
    assert len(fig.layout.annotations) == 2
