"""The stand-in VLM's eyes: colour, layout and arm reading from pixels only.

Synthetic frames check the colour logic in isolation; real MuJoCo renders (driven by the
scripted skills, graded against the world's state, JPEG-roundtripped as the server receives
them) check that it reads the actual scene. Accuracy figures are printed (pytest -s).
"""

from __future__ import annotations

from collections import Counter

import numpy as np
import pytest

from hime.sim import catalog, perception
from hime.sim.perception import INGREDIENTS, TOYS, see, see_pair
from perception_helpers import (
    TASKS,
    Episode,
    box_view,
    canvas,
    card_view,
    finish,
    jpeg,
    plate_view,
    run_episode,
)

KIND = {"box": "box_interior", "bowl": "bowl", "plate": "plate", "card": "card"}

# --------------------------------------------------------------------------------------------
# synthetic frames


def test_every_catalog_colour_is_read_back_under_shading_and_jpeg() -> None:
    rng = np.random.default_rng(0)
    for vocabulary in (TOYS, INGREDIENTS):
        palette = perception.palette_for(vocabulary)
        for name in vocabulary:
            for k in (0.6, 0.8, 1.0):
                img = canvas(catalog.TABLE_RGB)
                img[80:140, 80:140] = np.asarray(catalog.OBJECTS[name].rgb) * k
                labels = perception.label_pixels(finish(img, rng, noise=2.0), palette)
                centre = Counter(labels[95:125, 95:125].ravel().tolist()).most_common(1)[0][0]
                assert palette.names[centre] == name, (name, k)
                assert palette.names[Counter(labels[5:40, 5:40].ravel().tolist()).most_common(1)[0][0]] == "table"


def test_twins_are_told_apart_only_by_the_vocabulary() -> None:
    img = canvas(catalog.TABLE_RGB)
    img[80:140, 80:140] = catalog.OBJECTS["tomato"].rgb
    frame = finish(img, np.random.default_rng(1), quality=None)
    for vocabulary, want in ((TOYS, "red block"), (INGREDIENTS, "tomato")):
        palette = perception.palette_for(vocabulary)
        labels = perception.label_pixels(frame, palette)
        assert palette.names[labels[110, 110]] == want


def test_palette_rejects_names_outside_the_catalog() -> None:
    with pytest.raises(ValueError, match="not catalog objects"):
        perception.palette_for(["red block", "unicorn"])


def test_recipe_cards_are_counted_exactly() -> None:
    rng = np.random.default_rng(2)
    for _ in range(30):
        names = [str(n) for n in rng.choice(INGREDIENTS, size=int(rng.integers(1, 4)), replace=False)]
        recipe = {n: int(rng.integers(1, 5)) for n in names}
        read = perception.read_recipe(card_view(recipe, rng))
        assert read == recipe
        assert list(read or {}) == list(recipe)  # in the card's row order: a recipe is followed row by row


def test_box_interior_contents_and_an_empty_box() -> None:
    rng = np.random.default_rng(3)
    palette = perception.palette_for(TOYS)
    for name in TOYS:
        reading = perception.read_wrist(box_view(name, rng), palette)
        assert (reading.kind, reading.objects) == ("box_interior", [name])
    empty = perception.read_wrist(box_view(None, rng), palette)
    assert (empty.kind, empty.objects) == ("box_interior", [])


def test_a_plate_with_objects_is_not_a_recipe_card() -> None:
    rng = np.random.default_rng(4)
    palette = perception.palette_for(INGREDIENTS)
    reading = perception.read_wrist(plate_view(["tomato", "cheese", "lettuce"], rng), palette)
    assert reading.kind == "plate" and reading.recipe is None
    assert sorted(reading.objects) == ["cheese", "lettuce", "tomato"]


def test_bare_table_and_nothing_recognisable() -> None:
    rng = np.random.default_rng(5)
    palette = perception.palette_for(TOYS)
    assert perception.read_wrist(finish(canvas(catalog.TABLE_RGB), rng), palette).kind == "table"
    assert perception.read_wrist(finish(canvas((0, 128, 255)), rng), palette).kind is None


def test_bad_images_are_refused_clearly() -> None:
    with pytest.raises(ValueError, match="composite"):
        see(np.zeros((224, 224, 3), dtype=np.uint8))
    with pytest.raises(ValueError, match="uint8"):
        see(np.zeros((224, 448, 3), dtype=np.float32))
    with pytest.raises(ValueError, match="two 224x224"):
        see_pair(np.zeros((100, 100, 3), dtype=np.uint8), np.zeros((100, 100, 3), dtype=np.uint8))
    with pytest.raises(ValueError, match="not catalog places"):
        see(np.zeros((224, 448, 3), dtype=np.uint8), places=["kitchen"])


def test_front_camera_projection_round_trips_through_the_table_plane() -> None:
    cam = perception.FRONT_CAMERA
    for place in catalog.PLACES.values():
        row, col = cam.project((place.xyz[0], place.xyz[1], 0.02))
        assert 0 <= row < 224 and 0 <= col < 224, place.name
        xy = cam.on_plane(row, col, 0.02)
        assert xy is not None and np.allclose(xy, place.xyz[:2], atol=1e-6)


# --------------------------------------------------------------------------------------------
# real renders


@pytest.fixture(scope="module")
def episodes() -> list[Episode]:
    """One full scripted episode per task (every 20th frame and each subtask's last frame)."""
    return [run_episode(make(3), stride=20) for make in TASKS.values()]


def _sights(ep: Episode) -> list[perception.Sight]:
    return [see(np.hstack([jpeg(s.wrist), jpeg(s.front)]), vocabulary=ep.vocabulary) for s in ep.shots]


@pytest.fixture(scope="module")
def read(episodes: list[Episode]) -> list[tuple[Episode, list[perception.Sight]]]:
    return [(ep, _sights(ep)) for ep in episodes]


def _rate(hits: int, total: int) -> float:
    return hits / total if total else 1.0


def test_the_composite_is_wrist_left_front_right(episodes: list[Episode]) -> None:
    ep = episodes[0]
    shot = next(s for s in ep.shots if s.subtask.startswith("inspect") and s.last)
    right = see(np.hstack([shot.wrist, shot.front]), vocabulary=ep.vocabulary)
    swapped = see(np.hstack([shot.front, shot.wrist]), vocabulary=ep.vocabulary)
    assert right.wrist_place_kind == "box_interior"
    assert swapped.wrist_place_kind != "box_interior"


def test_the_home_pose_signature_matches_the_scene(episodes: list[Episode]) -> None:
    """`_HOME_BAR` was measured once on the home render; a changed arm or camera must fail here."""
    for ep in episodes:
        start = ep.shots[0]
        assert start.at_home
        palette = perception.palette_for(ep.vocabulary)
        arm = perception.label_pixels(jpeg(start.front), palette) == palette.names.index(perception.ARM)
        top = arm[: perception._HORIZON_ROW]
        widths = top.sum(axis=1)
        cols = np.nonzero(top.any(axis=0))[0]
        measured = (int(np.argmax(widths)), int(widths.max()), (int(cols.min()), int(cols.max())))
        row, width, (lo, hi) = perception._HOME_BAR
        assert abs(measured[0] - row) <= 1 and abs(measured[1] - width) <= 2, measured
        assert abs(measured[2][0] - lo) <= 2 and abs(measured[2][1] - hi) <= 2, measured


def test_real_renders_inspection_views(read: list[tuple[Episode, list[perception.Sight]]]) -> None:
    """While the arm holds an inspection, the wrist view names the place kind and its contents."""
    kind = contents = recipe = over = total = boxes = cards = 0
    for ep, sights in read:
        for shot, sight in zip(ep.shots, sights, strict=True):
            place = shot.subtask.removeprefix("inspect ")
            if not shot.subtask.startswith("inspect") or shot.looking_into != place:
                continue
            total += 1
            want = KIND[catalog.PLACES[place].kind]
            kind += sight.wrist_place_kind == want
            over += sight.wrist_over in (None, place)
            if want == "box_interior":
                boxes += 1
                contents += sorted(sight.wrist_objects) == sorted(set(shot.inside.get(place, [])))
            if want == "card":
                cards += 1
                recipe += sight.recipe == shot.recipe and list(sight.recipe or {}) == list(shot.recipe or {})
    print(f"\ninspection frames {total}: kind {_rate(kind, total):.0%}, box contents {_rate(contents, boxes):.0%} "
          f"of {boxes}, recipe {_rate(recipe, cards):.0%} of {cards}, wrist_over not wrong {_rate(over, total):.0%}")
    assert boxes >= 10 and cards >= 3
    assert _rate(kind, total) >= 0.9
    assert _rate(contents, boxes) >= 0.95
    assert _rate(recipe, cards) >= 0.9
    assert over == total


def test_real_renders_front_layout_held_and_home(read: list[tuple[Episode, list[perception.Sight]]]) -> None:
    placed = seen = extra = 0
    held = Counter()
    home = Counter()
    for ep, sights in read:
        for shot, sight in zip(ep.shots, sights, strict=True):
            for obj, where in shot.on_table_all.items():
                seen += 1
                placed += sight.front_objects.get(obj) in where
            extra += sum(1 for obj in sight.front_objects if obj not in shot.on_table and obj != shot.held)
            held[(shot.held is not None, sight.held == shot.held if sight.held else None)] += 1
            home[(shot.at_home, sight.arm_home)] += 1
    said_held = held[(True, True)] + held[(False, False)] + held[(True, False)]
    print(f"\nfront objects {_rate(placed, seen):.0%} of {seen} (extra {extra}); held precision "
          f"{_rate(held[(True, True)], said_held):.0%} recall {_rate(held[(True, True)], held[(True, True)] + held[(True, None)]):.0%}; "
          f"arm_home {dict(home)}")
    assert _rate(placed, seen) >= 0.9
    assert extra <= 0.02 * sum(len(e.shots) for e, _ in read)
    assert _rate(held[(True, True)], said_held) >= 0.9
    assert _rate(held[(True, True)], held[(True, True)] + held[(True, None)]) >= 0.6
    assert home[(True, False)] == 0 and home[(False, True)] == 0


def test_real_renders_end_of_pick_shows_the_result(read: list[tuple[Episode, list[perception.Sight]]]) -> None:
    """The last frame of a pick-and-place shows the object at its destination, out of the gripper."""
    ok = total = 0
    for ep, sights in read:
        for shot, sight in zip(ep.shots, sights, strict=True):
            if not (shot.last and shot.subtask.startswith("pick")):
                continue
            obj = shot.subtask.split(" from ")[0].removeprefix("pick up ")
            dst = shot.subtask.split(" place it to ")[1]
            total += 1
            assert sight.held != obj
            if catalog.PLACES[dst].kind in ("box", "bowl"):
                ok += (sight.wrist_place_kind == KIND[catalog.PLACES[dst].kind] and obj in sight.wrist_objects
                       and sight.wrist_over in (None, dst))
            else:
                ok += sight.front_objects.get(obj) == dst
    print(f"\nend of pick: result visible {ok}/{total}")
    assert total >= 10 and _rate(ok, total) >= 0.9


@pytest.mark.slow
def test_twenty_seeds_per_task_box_contents_recipes_and_layouts() -> None:
    """Across 20 seeds per task: inspected box contents, recipes, and the start layout."""
    figures = Counter()
    for make in TASKS.values():
        for seed in range(20):
            ep = run_episode(make(seed), stride=10_000, only="inspect")
            for shot in ep.shots:
                sight = see(np.hstack([jpeg(shot.wrist), jpeg(shot.front)]), vocabulary=ep.vocabulary)
                if shot.subtask == "start":
                    figures["layout", all(sight.front_objects.get(o) in w for o, w in shot.on_table_all.items())] += 1
                    figures["home", sight.arm_home] += 1
                    continue
                place = shot.subtask.removeprefix("inspect ")
                if catalog.PLACES[place].kind == "box":
                    figures["box", sorted(sight.wrist_objects) == sorted(set(shot.inside.get(place, [])))] += 1
                else:
                    figures["recipe", sight.recipe == shot.recipe] += 1
    print("\n" + ", ".join(f"{k}: {figures[k, True]}/{figures[k, True] + figures[k, False]}" for k in ("box", "recipe", "layout", "home")))
    for key, floor in (("box", 0.95), ("recipe", 0.95), ("layout", 0.9), ("home", 1.0)):
        assert _rate(figures[key, True], figures[key, True] + figures[key, False]) >= floor, key
