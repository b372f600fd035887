"""What the cameras show in the task scenes: hidden contents, black box interiors, the recipe."""

from __future__ import annotations

import numpy as np
import pytest

from hime.sim import catalog
from hime.sim.harness import SimEpisode
from sim_helpers import drive


def _visible(ep: SimEpisode, camera: str, obj: str) -> int:
    seg = ep.robot.render_segmentation(camera)
    return int(np.isin(seg, ep.robot.body_geoms(obj)).sum())


@pytest.fixture(scope="module")
def search():
    with SimEpisode("object_search", 0, grasp_failure_rate=0.0) as ep:
        yield ep


def test_box_contents_hidden_from_front_and_table_objects_seen(search: SimEpisode) -> None:
    for box, kind in search.task.secrets["hidden"].items():
        obj = next(o for o in search.robot.contents(box) if o.startswith(kind))
        assert _visible(search, "front", obj) == 0, f"{obj} in {box} seen by the front camera"
    for kind in search.task.secrets["table_objects"]:
        assert _visible(search, "front", f"{kind}#2") > 15


def test_inspecting_a_box_shows_black_interior_and_its_content(search: SimEpisode) -> None:
    box = "right box"
    kind = search.task.secrets["hidden"][box]
    drive(search.robot, search.policy, f"inspect {box}")
    assert search.robot.inspected(box)
    wrist = search.robot.observe().images["wrist"].astype(int)
    black = (wrist.max(axis=2) < 40).mean()
    assert black > 0.2, f"only {black:.0%} of the wrist view is box-black"
    obj = next(o for o in search.robot.contents(box) if o.startswith(kind))
    assert _visible(search, "wrist", obj) > 80
    rgb = np.array(catalog.OBJECTS[kind].rgb)
    close = (np.abs(wrist - rgb).max(axis=2) < 40).sum()
    assert close > 40  # its catalog colour, lit face-on


def test_recipe_card_readable_in_wrist_view_and_bowl_hides_contents() -> None:
    with SimEpisode("counting", 3, grasp_failure_rate=0.0) as ep:
        recipe = ep.task.secrets["recipe"]
        model_geoms = ep.robot.geom_names()
        icons = [i for i, n in enumerate(model_geoms) if n.startswith("recipe_card_icon")]
        assert len(icons) == sum(recipe.values())
        assert not np.isin(ep.robot.render_segmentation("front"), icons).any()  # unreadable from the front
        drive(ep.robot, ep.policy, "inspect recipe card")
        assert np.isin(ep.robot.render_segmentation("wrist"), icons).sum() > 200
        assert ep.robot.inspected("recipe card")
        wrist = ep.robot.observe().images["wrist"].astype(int)
        for ing, n in recipe.items():
            px = (np.abs(wrist - np.array(catalog.OBJECTS[ing].rgb)).max(axis=2) < 35).sum()
            assert px > 60 * n * 0.5, f"{ing}: {px} px for {n} patches"
        plate = ep.task.secrets["plates"][next(iter(recipe))]
        obj = ep.robot.contents(plate)[0]
        assert _visible(ep, "front", obj) > 15
        ep.robot.put(obj, "bowl")
        assert ep.robot.place_of(obj) == "bowl"
        assert _visible(ep, "front", obj) == 0


@pytest.mark.parametrize("seed", [1, 2])
def test_full_boxes_and_a_full_bowl_stay_hidden(seed: int) -> None:
    with SimEpisode("object_search", seed) as ep:
        sec = ep.task.secrets
        ep.robot.put(sec["added"], sec["favourite_box"])
        for kind, box in sec["targets"].items():
            ep.robot.put(f"{kind}#2", box)
        for box in sec["hidden"]:
            objs = ep.robot.contents(box)
            assert len(objs) == 2
            assert all(_visible(ep, "front", o) == 0 for o in objs), box
    with SimEpisode("counting", seed) as ep:
        items = [o for p in ("left plate", "middle plate", "right plate") for o in ep.robot.contents(p)][:6]
        for o in items:
            ep.robot.put(o, "bowl")
        assert sorted(ep.robot.contents("bowl")) == sorted(items)
        assert all(_visible(ep, "front", o) == 0 for o in items)
