"""The wire-protocol parsers on loose, real-model-like replies; truncation refused; round trips."""

from __future__ import annotations

import random
import string
from typing import Any

import pytest

from hime.errors import HimeError, ProtocolError
from hime.schema import MemoryOperation, PlanItem, PlanList
from hime.vlm.protocol import (
    clean_subtask_text,
    current_subtask_text,
    normalize_tags,
    parse_flat_reply,
    parse_planner_reply,
    parse_sentry_reply,
    parse_transient_reply,
    render_flat_reply,
    render_planner_reply,
    render_sentry_reply,
    render_transient_reply,
)

PICK = "pick up red block from table and place it to left box"


def plan_of(reply: Any) -> list[tuple[str, str, str | None]]:
    assert reply.plan is not None
    return [(i.status, i.text, i.note) for i in reply.plan.items]


def op(type_: str, **fields: Any) -> dict[str, Any]:
    base = {
        "type": type_,
        "query": None,
        "id": None,
        "tags": [],
        "text": None,
        "image_index": None,
        "reason": None,
    }
    return {**base, **fields}


def ops_of(reply: Any) -> list[dict[str, Any]]:
    return [o.model_dump() for o in reply.operations]


# --------------------------------------------------------------------------------------------
# Sentry

SENTRY_CASES = [
    ("<status>done</status>", True),
    ("<status>not_done</status>", False),
    ("<STATUS> DONE </STATUS>", True),
    ("<Status>\n  Not_Done\n</Status>", False),
    ("<status>not done</status>", False),
    ("<status>not-done</status>", False),
    ("```xml\n<status>\ndone\n</status>\n```", True),
    ("The gripper released the block in the box.\n<status>done</status>\nThat is my verdict.", True),
    ("<status><!-- EXACTLY one of: done not_done --> done</status>", True),
    ("<status>\n<!-- EXACTLY one of:\n        done\n        not_done\n-->\nnot_done\n</status>", False),
    ("<think>Is it <status>done</status>? The arm is still moving.</think><status>not_done</status>", False),
    ("<think>maybe <status>not_done</status></think>\n\n<status>done</status>", True),
    ("reasoning without an opening tag </think> <status>done</status>", True),
    ("<status>**done**</status>", True),
    ("<status>`not_done`.</status>", False),
    ("<status>done</status> ... to be sure: <status>DONE</status>", True),
    ("<status>completed</status>", True),
    ("<status>done", True),  # an unclosed status at the end is still a clear word
    ("<status>DONE - the block is in the box</status>", True),
    ("<status>not done, the arm is still moving</status>", False),
    ("<status>not_done_yet</status>", False),
]


@pytest.mark.parametrize(("reply", "done"), SENTRY_CASES)
def test_sentry_loose(reply: str, done: bool) -> None:
    verdict = parse_sentry_reply(reply)
    assert verdict.done is done
    assert verdict.raw == reply


@pytest.mark.parametrize(
    ("reply", "reason"),
    [
        ("The subtask is done.", "no <status>"),
        ("", "no <status>"),
        ("<think>long reasoning <status>done</status> cut off", "unclosed <think>"),
        ("<status>maybe</status>", "neither"),
        ("<status></status>", "neither"),
        ("<status>done / not_done</status>", "both"),
        ("<status>done or not_done</status>", "both"),
        ("<status>doneish</status>", "neither"),
        ("<status><!-- EXACTLY one of: done not_done --></status>", "neither"),
        ("<status>done</status> wait, no: <status>not_done</status>", "conflicting"),
        ("<status>not", "neither"),
    ],
)
def test_sentry_refused(reply: str, reason: str) -> None:
    with pytest.raises(ProtocolError, match=reason):
        parse_sentry_reply(reply)


def test_protocol_error_is_a_value_error_and_hime_error() -> None:
    with pytest.raises(ValueError):
        parse_sentry_reply("nope")
    assert issubclass(ProtocolError, HimeError)


# --------------------------------------------------------------------------------------------
# Planner: looseness cases, each asserting the parsed content

CANONICAL = """<summary>
Inspected the left box; it holds a red ball.
</summary>

<memory_operations>
<operation>
  <type>CREATE</type>
  <tags>left_box, red_ball</tags>
  <text>The left box contains a red ball.</text>
  <image_path>3</image_path>
  <reason>seen in the wrist view</reason>
</operation>
</memory_operations>

<plan_list>
[done] inspect left box
[current] inspect middle box
[pending] inspect right box
</plan_list>
"""

CANON_PLAN = [
    ("done", "inspect left box", None),
    ("current", "inspect middle box", None),
    ("pending", "inspect right box", None),
]
CANON_OP = op(
    "CREATE",
    tags=["left_box", "red_ball"],
    text="The left box contains a red ball.",
    image_index=3,
    reason="seen in the wrist view",
)


def test_canonical_reply() -> None:
    reply = parse_planner_reply(CANONICAL)
    assert reply.summary == "Inspected the left box; it holds a red ball."
    assert ops_of(reply) == [CANON_OP]
    assert plan_of(reply) == CANON_PLAN
    assert reply.rejected == []
    assert reply.raw == CANONICAL


# (id, reply, expected operations or None to skip, expected plan or None for "no plan")
PLANNER_CASES: list[
    tuple[str, str, list[dict[str, Any]] | None, list[tuple[str, str, str | None]] | None]
] = [
    ("code-fence", f"```xml\n{CANONICAL}```", [CANON_OP], CANON_PLAN),
    ("fence-no-lang", f"Here you go:\n```\n{CANONICAL}\n```\nLet me know.", [CANON_OP], CANON_PLAN),
    (
        "think-with-tags-inside",
        "<think>Draft: <plan_list>[current] reset</plan_list> <operation><type>DELETE</type><id>1</id>"
        f"</operation> no, better:</think>\n{CANONICAL}",
        [CANON_OP],
        CANON_PLAN,
    ),
    (
        "prose-around",
        f"Sure! Based on the frames:\n\n{CANONICAL}\n\nI hope this helps.",
        [CANON_OP],
        CANON_PLAN,
    ),
    (
        "unescaped-amp-and-lt",
        "<memory_operations><operation><type>CREATE</type><tags>recipe</tags>"
        "<text>salt & pepper; fewer than <3 tomatoes & 2 <cheese></text></operation></memory_operations>"
        "<plan_list>[current] inspect recipe card</plan_list>",
        [op("CREATE", tags=["recipe"], text="salt & pepper; fewer than <3 tomatoes & 2 <cheese>")],
        [("current", "inspect recipe card", None)],
    ),
    (
        "escaped-entities",
        "<memory_operations><operation><type>CREATE</type><tags>note</tags>"
        "<text>Tom &amp; Lily&#39;s &quot;toy&quot; &lt;duck&gt;</text></operation></memory_operations>"
        "<plan_list>[current] pick up toy duck from spot 1 and place it to storage box</plan_list>",
        [op("CREATE", tags=["note"], text='Tom & Lily\'s "toy" <duck>')],
        [("current", "pick up toy duck from spot 1 and place it to storage box", None)],
    ),
    (
        "template-comments-left-in",
        "<summary>\n  <!-- Concise reasoning summarizing observations and memory interaction -->\nok\n</summary>\n"
        "<memory_operations>\n  <!-- Turn 1: QUERY only. Turn 2: CRUD operations. -->\n"
        "<operation><type>QUERY</type><query>left_box</query><reason>find it</reason></operation>\n"
        "</memory_operations>\n<plan_list>\n  <!-- Turn 1: EMPTY.\n       Turn 2: Finalized plan list.\n"
        "       [done] ...\n       [current] ...\n       [pending] ...\n  -->\n</plan_list>",
        [op("QUERY", query="left_box", reason="find it")],
        None,
    ),
    (
        "uppercase-tags-and-words",
        "<SUMMARY>s</SUMMARY><MEMORY_OPERATIONS><OPERATION><TYPE>query</TYPE><QUERY>Red Ball</QUERY>"
        "</OPERATION></MEMORY_OPERATIONS><PLAN_LIST>[DONE] inspect left box\n[CURRENT] reset</PLAN_LIST>",
        [op("QUERY", query="Red Ball")],
        [("done", "inspect left box", None), ("current", "reset", None)],
    ),
    (
        "type-mixed-case-with-label",
        "<memory_operations><operation><type> (2) Create </type><tags>a</tags><text>t</text></operation>"
        "</memory_operations><plan_list>[Current] reset</plan_list>",
        [op("CREATE", tags=["a"], text="t")],
        [("current", "reset", None)],
    ),
    (
        "tags-json-list",
        '<memory_operations><operation><type>CREATE</type><tags>["Left Box", "RED-ball", "left box"]</tags>'
        "<text>x</text></operation></memory_operations><plan_list>[current] reset</plan_list>",
        [op("CREATE", tags=["left_box", "red_ball"], text="x")],
        [("current", "reset", None)],
    ),
    (
        "tags-newline-separated",
        "<memory_operations><operation><type>CREATE</type><tags>\n  lily\n  likes\n\n  blue_ball\n</tags>"
        "<text>Lily likes the blue ball.</text></operation></memory_operations><plan_list>[current] reset</plan_list>",
        [op("CREATE", tags=["lily", "likes", "blue_ball"], text="Lily likes the blue ball.")],
        [("current", "reset", None)],
    ),
    (
        "tags-single-quoted-list",
        "<memory_operations><operation><type>CREATE</type><tags>['bowl', 'tomato',]</tags><text>2 in bowl</text>"
        "</operation></memory_operations><plan_list>[current] reset</plan_list>",
        [op("CREATE", tags=["bowl", "tomato"], text="2 in bowl")],
        [("current", "reset", None)],
    ),
    (
        "tags-as-children",
        "<memory_operations><operation><type>CREATE</type><tags><tag>spot_1</tag><tag>Toy Duck</tag></tags>"
        "<text>duck on spot 1</text></operation></memory_operations><plan_list>[current] reset</plan_list>",
        [op("CREATE", tags=["spot_1", "toy_duck"], text="duck on spot 1")],
        [("current", "reset", None)],
    ),
    (
        "image-path-variants",
        "<memory_operations>"
        "<operation><type>CREATE</type><tags>a</tags><text>1</text><image_path>IMG#2</image_path></operation>"
        "<operation><type>CREATE</type><tags>b</tags><text>2</text><image_path>image 4</image_path></operation>"
        "<operation><type>CREATE</type><tags>c</tags><text>3</text><image_path>frame_5.jpg</image_path></operation>"
        "<operation><type>CREATE</type><tags>d</tags><text>4</text><image_path>none</image_path></operation>"
        "<operation><type>CREATE</type><tags>e</tags><text>5</text><image_path></image_path></operation>"
        "<operation><type>CREATE</type><tags>f</tags><text>6</text><image_path>null</image_path></operation>"
        "</memory_operations><plan_list>[current] reset</plan_list>",
        [
            op("CREATE", tags=["a"], text="1", image_index=2),
            op("CREATE", tags=["b"], text="2", image_index=4),
            op("CREATE", tags=["c"], text="3", image_index=5),
            op("CREATE", tags=["d"], text="4"),
            op("CREATE", tags=["e"], text="5"),
            op("CREATE", tags=["f"], text="6"),
        ],
        [("current", "reset", None)],
    ),
    (
        "image-number-named-beats-other-numbers",
        "<memory_operations>"
        "<operation><type>CREATE</type><tags>a</tags><text>1</text>"
        "<image_path>IMG#2 (wrist view at step 140)</image_path></operation>"
        "<operation><type>CREATE</type><tags>b</tags><text>2</text><image_path>IMG#3, IMG#5</image_path></operation>"
        "<operation><type>CREATE</type><tags>c</tags><text>3</text>"
        "<image_path>runs/2026/frames/frame_0007.jpg</image_path></operation>"
        "</memory_operations><plan_list>[current] reset</plan_list>",
        [
            op("CREATE", tags=["a"], text="1", image_index=2),
            op("CREATE", tags=["b"], text="2", image_index=5),
            op("CREATE", tags=["c"], text="3", image_index=7),
        ],
        [("current", "reset", None)],
    ),
    (
        "paper-data-value-field",
        "<memory_operations><operation><type>CREATE</type><tags>recipe</tags>"
        "<data><type>text</type><value>one serving: 2 tomatoes</value></data></operation></memory_operations>"
        "<plan_list>[current] reset</plan_list>",
        [op("CREATE", tags=["recipe"], text="one serving: 2 tomatoes")],
        [("current", "reset", None)],
    ),
    (
        "id-variants",
        "<memory_operations>"
        "<operation><type>UPDATE</type><id>#3</id><tags>past, left_box</tags><text>(past) red ball</text></operation>"
        "<operation><type>DELETE</type><id>id 7</id><reason>duplicate</reason></operation>"
        "<operation><type>DELETE</type><id> 12 </id></operation>"
        "</memory_operations><plan_list>[current] reset</plan_list>",
        [
            op("UPDATE", id=3, tags=["past", "left_box"], text="(past) red ball"),
            op("DELETE", id=7, reason="duplicate"),
            op("DELETE", id=12),
        ],
        [("current", "reset", None)],
    ),
    (
        "numbered-plan-lines",
        "<plan_list>\n1. [done] inspect left box\n2) [current] inspect middle box\n3. [pending] reset\n</plan_list>",
        [],
        [
            ("done", "inspect left box", None),
            ("current", "inspect middle box", None),
            ("pending", "reset", None),
        ],
    ),
    (
        "bulleted-plan-lines",
        "<plan_list>\n- [done] inspect left box\n* [current] inspect middle box\n• [pending] reset\n</plan_list>",
        [],
        [
            ("done", "inspect left box", None),
            ("current", "inspect middle box", None),
            ("pending", "reset", None),
        ],
    ),
    (
        "step-prefixes",
        "<plan_list>\n[done] Step 1: inspect left box\nStep 2: [current] inspect middle box\n"
        "[pending] Step 3. reset\n</plan_list>",
        [],
        [
            ("done", "inspect left box", None),
            ("current", "inspect middle box", None),
            ("pending", "reset", None),
        ],
    ),
    (
        "status-any-case",
        "<plan_list>\n[DONE] inspect left box\n[Current] inspect middle box\n[PeNdInG] reset\n</plan_list>",
        [],
        [
            ("done", "inspect left box", None),
            ("current", "inspect middle box", None),
            ("pending", "reset", None),
        ],
    ),
    (
        "notes-in-parentheses",
        f"<plan_list>\n[done] inspect recipe card (needs 2 tomatoes)\n[current] {PICK} (first of two)\n"
        "[pending] reset\n</plan_list>",
        [],
        [
            ("done", "inspect recipe card", "needs 2 tomatoes"),
            ("current", PICK, "first of two"),
            ("pending", "reset", None),
        ],
    ),
    (
        "no-current-promotes-first-pending",
        "<plan_list>\n[done] inspect left box\n[pending] inspect middle box\n[pending] reset\n</plan_list>",
        [],
        [
            ("done", "inspect left box", None),
            ("current", "inspect middle box", None),
            ("pending", "reset", None),
        ],
    ),
    (
        "all-done-no-current",
        "<plan_list>\n[done] inspect left box\n[done] reset\n</plan_list>",
        [],
        [("done", "inspect left box", None), ("done", "reset", None)],
    ),
    (
        "two-currents-keep-first",
        "<plan_list>\n[current] inspect left box\n[current] inspect middle box\n[pending] reset\n</plan_list>",
        [],
        [
            ("current", "inspect left box", None),
            ("pending", "inspect middle box", None),
            ("pending", "reset", None),
        ],
    ),
    (
        "lines-without-status-ignored",
        "<plan_list>\nHere is the plan:\n[done] inspect left box\n[current] reset\nThat's all.\n</plan_list>",
        [],
        [("done", "inspect left box", None), ("current", "reset", None)],
    ),
    (
        "plan-on-one-line",
        "<plan_list>[done] inspect left box [current] inspect middle box [pending] reset</plan_list>",
        [],
        [
            ("done", "inspect left box", None),
            ("current", "inspect middle box", None),
            ("pending", "reset", None),
        ],
    ),
    (
        "trailing-period-and-markdown",
        f"<plan_list>\n**[done]** inspect left box.\n[current] **{PICK}**\n</plan_list>",
        [],
        [("done", "inspect left box", None), ("current", PICK, None)],
    ),
    (
        "empty-plan-turn1",
        "<summary>Need to look up the boxes.</summary>\n<memory_operations>\n"
        "<operation><type>QUERY</type><query>left_box</query></operation>\n"
        "<operation><type>QUERY</type><query>lily, likes</query></operation>\n"
        "</memory_operations>\n<plan_list>\n</plan_list>",
        [op("QUERY", query="left_box"), op("QUERY", query="lily, likes")],
        None,
    ),
    (
        "self-closing-empty-plan",
        "<memory_operations><operation><type>QUERY</type><query>bowl</query></operation></memory_operations>"
        "<plan_list/>",
        [op("QUERY", query="bowl")],
        None,
    ),
    (
        "operations-without-wrapper",
        "<summary>s</summary>\n<operation><type>QUERY</type><query>spot_1</query></operation>\n"
        "<plan_list></plan_list>",
        [op("QUERY", query="spot_1")],
        None,
    ),
    (
        "missing-operation-close-before-next",
        "<memory_operations><operation><type>QUERY</type><query>a</query>\n"
        "<operation><type>QUERY</type><query>b</query></operation></memory_operations><plan_list></plan_list>",
        [op("QUERY", query="a"), op("QUERY", query="b")],
        None,
    ),
    (
        "unclosed-field-inside-operation",
        "<memory_operations><operation><type>CREATE</type><tags>a, b<text>fact<reason>why</reason></operation>"
        "</memory_operations><plan_list>[current] reset</plan_list>",
        [op("CREATE", tags=["a", "b"], text="fact", reason="why")],
        [("current", "reset", None)],
    ),
    (
        "whitespace-in-tags-and-fields",
        "< memory_operations >\n< operation >\n<type>\n  DELETE\n</type>\n<id>\n 4\n</id>\n</ operation >\n"
        "</ memory_operations >\n< plan_list >\n   [current]    reset   \n</ plan_list >",
        [op("DELETE", id=4)],
        [("current", "reset", None)],
    ),
    (
        "query-given-as-tags",
        "<memory_operations><operation><type>QUERY</type><tags>left box</tags></operation></memory_operations>"
        "<plan_list></plan_list>",
        [op("QUERY", query="left_box")],
        None,
    ),
    (
        "type-synonyms",
        "<memory_operations><operation><type>ADD</type><tags>x</tags><text>y</text></operation>"
        "<operation><type>remove</type><id>2</id></operation></memory_operations><plan_list></plan_list>",
        [op("CREATE", tags=["x"], text="y"), op("DELETE", id=2)],
        None,
    ),
    (
        "plan-list-spelled-with-hyphen",
        "<memory-operations></memory-operations><plan-list>\n[current] reset\n</plan-list>",
        [],
        [("current", "reset", None)],
    ),
    (
        "multiline-text-squashed",
        "<memory_operations><operation><type>CREATE</type><tags>a</tags><text>line one\n   line two</text>"
        "</operation></memory_operations><plan_list>[current] reset</plan_list>",
        [op("CREATE", tags=["a"], text="line one line two")],
        [("current", "reset", None)],
    ),
    (
        "echoed-template-then-answer",
        "The format is <plan_list>[done] ...</plan_list>. My answer:\n"
        "<plan_list>\n[done] inspect left box\n[current] reset\n</plan_list>",
        [],
        [("done", "inspect left box", None), ("current", "reset", None)],
    ),
    (
        "trailing-status-style",
        "<plan_list>\ninspect left box [done]\nreset [current]\n</plan_list>",
        [],
        [("done", "inspect left box", None), ("current", "reset", None)],
    ),
    (
        "summary-unclosed-before-ops",
        "<summary>I looked around\n<memory_operations></memory_operations><plan_list>[current] reset</plan_list>",
        [],
        [("current", "reset", None)],
    ),
]


@pytest.mark.parametrize(
    ("reply", "ops", "plan"), [c[1:] for c in PLANNER_CASES], ids=[c[0] for c in PLANNER_CASES]
)
def test_planner_loose(
    reply: str, ops: list[dict[str, Any]] | None, plan: list[tuple[str, str, str | None]] | None
) -> None:
    parsed = parse_planner_reply(reply)
    if ops is not None:
        assert ops_of(parsed) == ops
    if plan is None:
        assert parsed.plan is None
    else:
        assert plan_of(parsed) == plan
        assert sum(1 for item in parsed.plan.items if item.status == "current") <= 1  # type: ignore[union-attr]


def test_at_least_thirty_looseness_cases() -> None:
    assert len(PLANNER_CASES) + len(SENTRY_CASES) >= 30
    assert len({c[0] for c in PLANNER_CASES}) == len(PLANNER_CASES)


def test_summary_text_decoded_and_unclosed_summary() -> None:
    reply = parse_planner_reply("<summary>A &amp; B, x < y</summary><plan_list>[current] reset</plan_list>")
    assert reply.summary == "A & B, x < y"
    reply = parse_planner_reply(PLANNER_CASES[-1][1])
    assert reply.summary == "I looked around"


def test_bad_operations_are_reported_not_dropped_silently() -> None:
    reply = parse_planner_reply(
        "<memory_operations>"
        "<operation><type>FROB</type><query>x</query></operation>"
        "<operation><query>no type</query></operation>"
        "<operation><type>CREATE</type><image_path>1</image_path></operation>"
        "<operation><type>UPDATE</type><id>abc</id><text>t</text></operation>"
        "<operation><type>UPDATE</type><id>2</id></operation>"
        "<operation><type>DELETE</type></operation>"
        "<operation><type>QUERY</type></operation>"
        "<operation><type>CREATE</type><tags>ok</tags><text>kept</text><image_path>first</image_path></operation>"
        "</memory_operations><plan_list>[current] reset</plan_list>"
    )
    assert ops_of(reply) == [op("CREATE", tags=["ok"], text="kept")]
    joined = "\n".join(reply.rejected)
    assert len(reply.rejected) == 8
    for needle in (
        "operation 1: unknown or missing <type> ('FROB')",
        "operation 2: unknown or missing <type> ('missing')",
        "operation 3 (CREATE): CREATE without <tags> and <text>",
        "operation 4 (UPDATE): UPDATE without a numeric <id> (got 'abc')",
        "operation 5 (UPDATE): UPDATE that changes nothing",
        "operation 6 (DELETE): DELETE without a numeric <id>",
        "operation 7 (QUERY): QUERY without a <query>",
        "operation 8 (CREATE): image_path 'first' is not a 1-based image index",
    ):
        assert needle in joined


def test_fields_irrelevant_to_the_type_are_dropped() -> None:
    reply = parse_planner_reply(
        "<memory_operations><operation><type>DELETE</type><id>5</id><tags>a</tags><text>t</text>"
        "<image_path>2</image_path><query>q</query></operation></memory_operations><plan_list></plan_list>"
    )
    assert ops_of(reply) == [op("DELETE", id=5)]


@pytest.mark.parametrize(
    ("reply", "reason"),
    [
        (
            "<summary>s</summary><memory_operations></memory_operations><plan_list>\n[done] inspect left box\n"
            "[current] pick up the red bl",
            "truncated reply: <plan_list> never closes",
        ),
        (
            "<memory_operations><operation><type>CREATE</type><tags>a</tags><text>the red ball is in the le",
            "truncated",
        ),
        (
            "<memory_operations><operation><type>QUERY</type><query>a</query></operation>\n"
            "<operation><type>CREATE</type><tags>a</tags>",
            "truncated reply: <operation> 2 never closes",
        ),
        (
            "<memory_operations><operation><type>QUERY</type><query>a</query></operation><operation><type>QUE",
            "truncated reply",
        ),
        (
            "<summary>s</summary><memory_operations></memory_operations><plan_list>[current] reset</plan_li",
            "truncated",
        ),
        (
            "<summary>s</summary><memory_operations></memory_operations><plan_list>[current] reset</plan_list>\n<summ",
            "truncated reply: it ends in the middle of a tag",
        ),
        ("<summary>I am still thinking about the boxes and", "truncated reply: <summary> never closes"),
        ("I think the robot should inspect the left box next.", "not the protocol"),
        ("", "not the protocol"),
        ("<summary>only a summary</summary>", "not the protocol"),
        ("<think>I will plan <plan_list>[current] reset</plan_list> and then", "unclosed <think>"),
        (
            "<plan_list>\ninspect left box\nreset\n</plan_list>",
            "none carries a \\[done\\]/\\[current\\]/\\[pending\\]",
        ),
        (
            "<memory_operations><operation><type>BOGUS</type></operation></memory_operations>",
            "nothing usable",
        ),
    ],
)
def test_planner_refused(reply: str, reason: str) -> None:
    with pytest.raises(ProtocolError, match=reason):
        parse_planner_reply(reply)


def test_empty_protocol_turn_is_valid() -> None:
    reply = parse_planner_reply(
        "<summary>nothing to look up</summary><memory_operations></memory_operations><plan_list></plan_list>"
    )
    assert reply.operations == [] and reply.plan is None and reply.rejected == []


# --------------------------------------------------------------------------------------------
# helpers


@pytest.mark.parametrize(
    ("given", "expected"),
    [
        ("a, b, c", ["a", "b", "c"]),
        (" Left Box ,RED  ball, ", ["left_box", "red_ball"]),
        ('["a", "b", "a"]', ["a", "b"]),
        ("left_box red_ball", ["left_box", "red_ball"]),
        ("left box", ["left_box"]),
        ("#lily; #likes", ["lily", "likes"]),
        ("a | b", ["a", "b"]),
        ("", []),
        ("none", []),
        (["X y", "x_y", ""], ["x_y"]),
        (None, []),
    ],
)
def test_normalize_tags(given: Any, expected: list[str]) -> None:
    assert normalize_tags(given) == expected


@pytest.mark.parametrize(
    ("given", "text", "note"),
    [
        ("Step 2: inspect left box (check colour)", "inspect left box", "check colour"),
        ("3. reset.", "reset", None),
        ("- **inspect middle box**", "inspect middle box", None),
        (f"  {PICK}  ", PICK, None),
        ("subtask 1 - inspect recipe card", "inspect recipe card", None),
    ],
)
def test_clean_subtask_text(given: str, text: str, note: str | None) -> None:
    assert clean_subtask_text(given) == (text, note)


def test_current_subtask_text() -> None:
    plan = PlanList(
        items=[
            PlanItem(status="done", text="inspect left box"),
            PlanItem(status="current", text="Step 2: inspect middle box (look for blue)"),
        ]
    )
    assert current_subtask_text(plan) == "inspect middle box"
    assert current_subtask_text(PlanList.from_texts(["a"], done=1)) is None
    assert current_subtask_text(None) is None


# --------------------------------------------------------------------------------------------
# transient baseline


@pytest.mark.parametrize(
    ("reply", "plan"),
    [
        (f"<subtask>{PICK}</subtask><is_complete>false</is_complete>", [("current", PICK, None)]),
        (
            "```xml\n<Subtask> Inspect left box </Subtask>\n<IS_COMPLETE>False</IS_COMPLETE>\n```",
            [("current", "Inspect left box", None)],
        ),
        (
            "<think><subtask>reset</subtask></think>Next:<subtask>inspect middle box (blue?)</subtask>",
            [("current", "inspect middle box", "blue?")],
        ),
        ("<subtask>reset</subtask>\n<is_complete>true</is_complete>", [("done", "reset", None)]),
        ("<subtask>none</subtask><is_complete>yes</is_complete>", [("done", "task complete", None)]),
        (
            "<subtask>put salt &amp; pepper to bowl</subtask><is_complete><!-- true or false --> false</is_complete>",
            [("current", "put salt & pepper to bowl", None)],
        ),
    ],
)
def test_transient_loose(reply: str, plan: list[tuple[str, str, str | None]]) -> None:
    parsed = parse_transient_reply(reply)
    assert plan_of(parsed) == plan
    assert parsed.plan is not None and parsed.plan.is_complete == (plan[0][0] == "done")


@pytest.mark.parametrize(
    ("reply", "reason"),
    [
        ("I would pick up the block.", "no <subtask>"),
        ("<subtask></subtask><is_complete>false</is_complete>", "empty <subtask>"),
        ("<subtask>pick up the red bl", "truncated"),
        ("<subtask>reset</subtask><is_complete>perhaps</is_complete>", "neither true nor false"),
    ],
)
def test_transient_refused(reply: str, reason: str) -> None:
    with pytest.raises(ProtocolError, match=reason):
        parse_transient_reply(reply)


# --------------------------------------------------------------------------------------------
# flat-memory baseline


@pytest.mark.parametrize(
    ("reply", "plan", "keyframes"),
    [
        (f'{{"action": "{PICK}", "keyframe_positions": [1, 4]}}', [("current", PICK, None)], [1, 4]),
        (
            '```json\n{"action": "inspect left box", "keyframe_positions": []}\n```',
            [("current", "inspect left box", None)],
            [],
        ),
        (
            "Looking at the frames, I choose:\n{'action': 'reset', 'keyframe_positions': [2, 2, 3,],}\nDone.",
            [("current", "reset", None)],
            [2, 3],
        ),
        ('{"action": "DONE", "keyframe_positions": [8]}', [("done", "task complete", None)], [8]),
        (
            '{"action": "Task complete.", "keyframe_positions": "3, 5"}',
            [("done", "task complete", None)],
            [3, 5],
        ),
        (
            '<think>{"action": "reset"}</think>{"Action": "inspect bowl", "keyframes": ["IMG#2", 0]}',
            [("current", "inspect bowl", None)],
            [2],
        ),
        (
            '{"action": "pick up Lily"s duck", "keyframe_positions": [1]}',
            [("current", 'pick up Lily"s duck', None)],
            [1],
        ),
        (
            '{"meta": {"confidence": 0.9}, "action": "reset", "keyframe_positions": [1],}',
            [("current", "reset", None)],
            [1],
        ),
    ],
)
def test_flat_loose(reply: str, plan: list[tuple[str, str, str | None]], keyframes: list[int]) -> None:
    parsed = parse_flat_reply(reply)
    assert plan_of(parsed) == plan
    assert parsed.keyframes == keyframes


@pytest.mark.parametrize(
    ("reply", "reason"),
    [
        ("reset the arm", "not the protocol"),
        ('{"keyframe_positions": [1]}', "not the protocol"),
        ('{"action": "", "keyframe_positions": [1]}', 'no "action"'),
        ('{"action": "reset", "keyframe_positions": {"a": 1}}', "not a list"),
    ],
)
def test_flat_refused(reply: str, reason: str) -> None:
    with pytest.raises(ProtocolError, match=reason):
        parse_flat_reply(reply)


# --------------------------------------------------------------------------------------------
# round trips over generated cases (seeded; hypothesis is not a dependency)

WORDS = ["red", "block", "left", "box", "Lily", "likes", "tomato", "bowl", "spot", "3", "the", "&", "<", ">",
         "x<y", "a&b", "café", "'quote'", '"dq"', "50%", "[tag]", "#1"]  # fmt: skip
SUBTASKS = ["inspect left box", "inspect recipe card", PICK, "reset",
            "pick up tomato from tomato plate and place it to bowl", "pick up toy duck from spot 2 and place it to plate"]  # fmt: skip


def _phrase(rng: random.Random, lo: int = 1, hi: int = 8) -> str:
    return " ".join(rng.choice(WORDS) for _ in range(rng.randint(lo, hi)))


def _tag(rng: random.Random) -> str:
    return "_".join(rng.choice(string.ascii_lowercase[:6]) + rng.choice(["", "box", "1"]) for _ in range(2))


def _operation(rng: random.Random) -> MemoryOperation:
    kind = rng.choice(["QUERY", "CREATE", "UPDATE", "DELETE"])
    reason = _phrase(rng) if rng.random() < 0.7 else None
    if kind == "QUERY":
        return MemoryOperation(type="QUERY", query=_phrase(rng, 1, 3), reason=reason)
    if kind == "DELETE":
        return MemoryOperation(type="DELETE", id=rng.randint(0, 500), reason=reason)
    tags = list(dict.fromkeys(_tag(rng) for _ in range(rng.randint(1, 5))))
    image = rng.randint(1, 8) if rng.random() < 0.5 else None
    return MemoryOperation(
        type=kind,
        id=rng.randint(0, 99) if kind == "UPDATE" else None,
        tags=tags,
        text=_phrase(rng),
        image_index=image,
        reason=reason,
    )


def _plan(rng: random.Random) -> PlanList | None:
    if rng.random() < 0.2:
        return None
    texts = [rng.choice(SUBTASKS) for _ in range(rng.randint(1, 7))]
    plan = PlanList.from_texts(texts, done=rng.randint(0, len(texts)))
    for item in plan.items:
        if rng.random() < 0.3:
            item.note = _phrase(rng, 1, 4).replace("(", "").replace(")", "")
    return plan


def test_planner_round_trip_many() -> None:
    rng = random.Random(20260712)
    for _ in range(300):
        summary = _phrase(rng, 0, 20)
        ops = [_operation(rng) for _ in range(rng.randint(0, 6))]
        plan = _plan(rng)
        if plan is None and not ops:
            ops = [MemoryOperation(type="QUERY", query="left_box")]
        text = render_planner_reply(summary, ops, plan)
        reply = parse_planner_reply(text)
        assert reply.summary == summary
        assert reply.operations == ops, text
        assert reply.plan == plan, text
        assert reply.rejected == []
        # the same reply, fenced and with reasoning, parses the same
        noisy = parse_planner_reply(
            f"<think>{render_planner_reply('x', [], None)}</think>\n```xml\n{text}\n```"
        )
        assert (noisy.operations, noisy.plan) == (ops, plan)


def test_sentry_transient_flat_round_trip() -> None:
    rng = random.Random(7)
    for done in (True, False):
        assert parse_sentry_reply(render_sentry_reply(done)).done is done
    for _ in range(100):
        subtask = rng.choice(SUBTASKS)
        complete = rng.random() < 0.3
        reply = parse_transient_reply(render_transient_reply(subtask, complete))
        assert plan_of(reply) == [("done" if complete else "current", subtask, None)]
        frames = list(dict.fromkeys(rng.randint(1, 16) for _ in range(rng.randint(0, 8))))
        flat = parse_flat_reply(render_flat_reply(subtask, frames))
        assert plan_of(flat) == [("current", subtask, None)] and flat.keyframes == frames
    assert parse_flat_reply(render_flat_reply("DONE", [])).plan.is_complete  # type: ignore[union-attr]
