"""Parse and render the models' wire formats (the paper's appendix), tolerant of how models write.

Real models wrap the XML in code fences, think aloud in `<think>` blocks, leave the template's
`<!-- -->` comments in, write `&` and `<` unescaped, vary case, number their plan lines and get
cut off by `max_tokens`. The prototype fed the whole reply to ElementTree, so one stray `&` gave an
empty plan and an empty plan ended the task. Here a small tag scanner extracts each element on its
own, so damage stays local: a bad operation is skipped and reported in `PlannerReply.rejected`;
only a reply whose meaning is unclear (truncated, no status, not the protocol) raises
`ProtocolError` with the reason, which the Planner can hand back to the model.

Everything here is pure (no I/O), so it is cheap to test on many replies.
"""

from __future__ import annotations

import ast
import html
import itertools
import json
import re
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from typing import Any

from hime.errors import ProtocolError
from hime.schema import MemoryOperation, OpType, PlanItem, PlanList, PlannerReply, PlanStatus, SentryVerdict

__all__ = [
    "ProtocolError",
    "clean_subtask_text",
    "current_subtask_text",
    "normalize_tags",
    "parse_flat_reply",
    "parse_planner_reply",
    "parse_sentry_reply",
    "parse_transient_reply",
    "render_flat_reply",
    "render_planner_reply",
    "render_sentry_reply",
    "render_transient_reply",
]

_F = re.IGNORECASE | re.DOTALL

# --------------------------------------------------------------------------------------------
# clean-up shared by every format

_THINK_BLOCK = re.compile(r"<\s*(think|thinking)\b[^<>]*>.*?<\s*/\s*\1\s*>", _F)
_THINK_OPEN = re.compile(r"<\s*(?:think|thinking)\b[^<>]*>", _F)
_THINK_CLOSE = re.compile(r"<\s*/\s*(?:think|thinking)\s*>", _F)
_COMMENT = re.compile(r"<!--.*?-->", _F)
_FENCE = re.compile(r"```[\w+-]*")
_CUT_MID_TAG = re.compile(r"<\s*/?\s*[A-Za-z_][\w-]*(?:\s[^<>]*)?$")
_ENTITY = re.compile(r"&(?:amp|lt|gt|quot|apos|nbsp|#\d{1,7}|#x[0-9a-fA-F]{1,6});", re.IGNORECASE)
_NULLISH = {"", "none", "null", "nil", "n/a", "na", "-", "--", "empty", "no", "no image", "nothing"}


@dataclass
class _Clean:
    text: str
    unclosed_think: bool


def _clean(text: str) -> _Clean:
    """Drop reasoning blocks, comments and code fences: none of them carries the answer.

    A `</think>` with no opening tag (chat templates that put `<think>` in the prompt) drops all
    before it; an unclosed `<think>` drops all after it (the model ran out of tokens thinking).
    """
    text = _THINK_BLOCK.sub(" ", text)
    closes = list(_THINK_CLOSE.finditer(text))
    if closes:
        text = text[closes[-1].end() :]
    opened = _THINK_OPEN.search(text)
    unclosed = opened is not None
    if opened:
        text = text[: opened.start()]
    text = _COMMENT.sub(" ", text)
    text = text.replace("<!--", " ").replace("-->", " ")
    text = _FENCE.sub("\n", text)
    return _Clean(text, unclosed)


def _decode(value: str) -> str:
    """Decode the few entities models write; a bare `&` (as in "salt & pepper") stays as it is."""
    return _ENTITY.sub(lambda m: html.unescape(m.group(0)), value)


def _escape(value: str) -> str:
    return value.replace("&", "&amp;").replace("<", "&lt;").replace(">", "&gt;")


def _squash(value: str) -> str:
    return " ".join(_decode(value).split())


def _is_nullish(value: str | None) -> bool:
    return value is None or value.strip().strip("'\"`*.").lower() in _NULLISH


# --------------------------------------------------------------------------------------------
# a tolerant element scanner


@dataclass
class _Block:
    content: str
    closed: bool
    start: int
    end: int


def _open_re(name: str) -> re.Pattern[str]:
    return re.compile(rf"<\s*(?:{name})\b[^<>]*>", _F)


def _close_re(name: str) -> re.Pattern[str]:
    return re.compile(rf"<\s*/\s*(?:{name})\s*>", _F)


class _Element:
    """Finds `<name ...>content</name>` blocks without requiring well-formed XML around them."""

    def __init__(self, name: str, label: str) -> None:
        self.open = _open_re(name)
        self.close = _close_re(name)
        self.label = label

    def blocks(self, text: str, stop: re.Pattern[str] | None = None) -> list[_Block]:
        """Each occurrence; an unclosed one ends at the next opening of itself, at `stop`, or at the end.

        `closed=False` with `end == len(text)` is what truncation looks like.
        """
        out: list[_Block] = []
        pos = 0
        while m := self.open.search(text, pos):
            if m.group(0).rstrip(" >").endswith("/"):  # <plan_list/>
                out.append(_Block("", True, m.start(), m.end()))
                pos = m.end()
                continue
            close = self.close.search(text, m.end())
            again = self.open.search(text, m.end())
            if close and (again is None or close.start() < again.start()):
                out.append(_Block(text[m.end() : close.start()], True, m.start(), close.end()))
                pos = close.end()
                continue
            ends = [again.start()] if again else []
            if stop is not None and (s := stop.search(text, m.end())):
                ends.append(s.start())
            end = min(ends, default=len(text))
            out.append(_Block(text[m.end() : end], False, m.start(), end))
            pos = end
        return out

    def last(self, text: str, stop: re.Pattern[str] | None = None) -> _Block | None:
        """The last occurrence (a model that echoes the template first answers after it)."""
        blocks = self.blocks(text, stop)
        if not blocks:
            return None
        block = blocks[-1]
        if self.truncated(block, text):
            raise ProtocolError(f"truncated reply: <{self.label}> never closes")
        return block

    def last_lenient(self, text: str, stop: re.Pattern[str] | None = None) -> _Block | None:
        """Like `last`, but a truncated block is returned (the caller names what inside it was cut)."""
        blocks = self.blocks(text, stop)
        return blocks[-1] if blocks else None

    def truncated(self, block: _Block, text: str) -> bool:
        return not block.closed and block.end >= len(text.rstrip())


_SUMMARY = _Element("summary", "summary")
_MEMOPS = _Element(r"memory[_\- ]?operations?|operations", "memory_operations")
_PLAN = _Element(r"plan[_\- ]?list|plan", "plan_list")
_OPERATION = _Element(r"operation|op", "operation")
_STATUS = _Element("status", "status")
_SUBTASK = _Element(r"subtask|current[_\- ]?subtask|next[_\- ]?subtask", "subtask")
_IS_COMPLETE = _Element(r"is[_\- ]?complete(?:d)?|task[_\- ]?complete(?:d)?", "is_complete")

_FIELDS: dict[str, str] = {
    "type": r"type",
    "query": r"query",
    "id": r"id|record[_\- ]?id",
    "tags": r"tags",
    "text": r"text",
    "image": r"image(?:[_\- ]?(?:path|index|id))?",
    "reason": r"reason",
    "value": r"value|content",  # the paper's record "data (type, value)" written out as elements
}
_ANY_FIELD = "|".join(_FIELDS.values())
_FIELD_RE = {
    key: re.compile(
        rf"<\s*(?:{pat})\s*(?:\s[^<>]*)?>(.*?)(?:<\s*/\s*(?:{pat})\s*>|(?=<\s*/?\s*(?:{_ANY_FIELD})\s*(?:\s[^<>]*)?>)|\Z)",
        _F,
    )
    for key, pat in _FIELDS.items()
}


def _field(body: str, key: str) -> str | None:
    m = _FIELD_RE[key].search(body)
    return None if m is None else m.group(1)


def _check_not_cut(text: str) -> None:
    if _CUT_MID_TAG.search(text.rstrip()):
        raise ProtocolError("truncated reply: it ends in the middle of a tag")


# --------------------------------------------------------------------------------------------
# Sentry

_DONE_WORDS = {"done", "completed", "complete", "finished", "success", "succeeded", "yes", "true"}
_NOT_DONE_WORDS = {
    "not_done", "notdone", "not_completed", "not_complete", "incomplete", "not_finished",
    "unfinished", "in_progress", "ongoing", "no", "false", "not_yet",
}  # fmt: skip


_LEADING_VERDICT = re.compile(r"(not_done|done)(?:[_.,;:!]+|$)")


def _verdict_word(value: str) -> bool | None:
    """True/False for a clear verdict, None for anything else (garbage or both)."""
    word = re.sub(r"[\s\-]+", "_", _decode(value).strip().strip("'\"`*.!:;").strip().lower())
    if word in _DONE_WORDS:
        return True
    if word in _NOT_DONE_WORDS:
        return False
    # a verdict followed by a justification: "done - the block is in the box"
    if (m := _LEADING_VERDICT.match(word)) and not _mentions_both(word):
        return m.group(1) == "done"
    return None


def _mentions_both(value: str) -> bool:
    """The template's "done / not_done" echoed back rather than a choice."""
    low = value.lower()
    rest = re.sub(r"not[\s_\-]*done", " ", low)
    return rest != low and re.search(r"(?<![a-z])done(?![a-z])", rest) is not None


def parse_sentry_reply(text: str) -> SentryVerdict:
    """`<status>done</status>` or `not_done` → a verdict; anything unclear raises `ProtocolError`.

    Several `<status>` tags are fine when they agree; conflicting ones, the template's
    "done / not_done" echoed back, or a word that is neither are refused, because a wrong `done`
    costs a Planner call and a wrong `not_done` costs only ten control steps.
    """
    cleaned = _clean(text)
    blocks = _STATUS.blocks(cleaned.text)
    if not blocks:
        hint = " (the reply is an unclosed <think> block)" if cleaned.unclosed_think else ""
        raise ProtocolError(f"no <status> in the Sentry reply{hint}")
    verdicts: set[bool] = set()
    unclear: list[str] = []
    for block in blocks:
        content = block.content if block.closed else re.split(r"<", block.content, maxsplit=1)[0]
        verdict = _verdict_word(content)
        if verdict is None:
            unclear.append(" ".join(content.split())[:60])
        else:
            verdicts.add(verdict)
    if any(_mentions_both(u) for u in unclear) and not verdicts:
        raise ProtocolError(f"ambiguous <status>: it names both done and not_done ({unclear[0]!r})")
    if len(verdicts) > 1:
        raise ProtocolError("conflicting <status> values: both done and not_done")
    if not verdicts:
        raise ProtocolError(f"<status> is neither done nor not_done: {unclear[0]!r}")
    return SentryVerdict(done=verdicts.pop(), raw=text)


def render_sentry_reply(done: bool) -> str:
    return f"<status>{'done' if done else 'not_done'}</status>"


# --------------------------------------------------------------------------------------------
# plan lines

_STATUS_WORDS: dict[str, PlanStatus] = {
    "done": "done", "completed": "done", "complete": "done", "finished": "done", "x": "done",
    "current": "current", "in_progress": "current", "in progress": "current", "active": "current",
    "next": "current", "doing": "current", "now": "current",
    "pending": "pending", "todo": "pending", "to do": "pending", "upcoming": "pending",
    "future": "pending", "not_started": "pending", "not started": "pending", "queued": "pending",
}  # fmt: skip
_STATUS_ALT = "|".join(sorted((re.escape(w) for w in _STATUS_WORDS), key=len, reverse=True))
_BRACKET = re.compile(rf"\[\s*({_STATUS_ALT})\s*\]", re.IGNORECASE)
_LEAD = re.compile(r"^(?:\s*(?:[-*•+·>]|\d+\s*[.):]|\(\d+\)|#+)\s*)*")
_STEP = re.compile(r"^(?:step|subtask|task)\s*\d+\s*[:.)\-]\s*|^\d+\s*[.):]\s+", re.IGNORECASE)
_NOTE = re.compile(r"^(.*?)\s*\(([^()]*)\)\s*$", re.DOTALL)
_DECOR = "*_~`\"' "


def clean_subtask_text(text: str) -> tuple[str, str | None]:
    """(subtask text, note): without bullets, "Step n:", markdown decoration or the trailing "(note)".

    The text is what the policy is conditioned on, so it must be the bare command.
    """
    text = _squash(text)
    text = _LEAD.sub("", text).strip(_DECOR)
    text = _STEP.sub("", text).strip(_DECOR)
    note = None
    if m := _NOTE.match(text):
        text, note = m.group(1).strip(_DECOR), (" ".join(m.group(2).split()) or None)
    text = text.rstrip(" .;:,").strip(_DECOR)
    return text, note


def current_subtask_text(plan: PlanList | None) -> str | None:
    """The current item's bare text ("Step 2: inspect left box (check colour)" → "inspect left box")."""
    item = None if plan is None else plan.current
    return None if item is None else clean_subtask_text(item.text)[0] or None


def _split_statuses(line: str) -> list[str]:
    """A plan written on one line ("[done] a [current] b") becomes one line per status."""
    starts = [m.start() for m in _BRACKET.finditer(line)]
    if len(starts) <= 1:
        return [line]
    cuts = [0, *starts[1:], len(line)]
    return [line[a:b] for a, b in itertools.pairwise(cuts)]


def _parse_plan(content: str, rejected: list[str]) -> PlanList | None:
    lines = [part for raw in content.splitlines() for part in _split_statuses(raw)]
    items: list[PlanItem] = []
    unmarked = 0
    for raw in lines:
        line = _LEAD.sub("", raw.strip()).strip(_DECOR)
        line = _STEP.sub("", line).strip(_DECOR)
        m = _BRACKET.search(line)
        if m is None:
            if line.strip(" -=*#"):
                unmarked += 1
            continue
        status = _STATUS_WORDS[m.group(1).lower()]
        after, before = line[m.end() :], line[: m.start()]
        item_text, note = clean_subtask_text(after if after.strip(_DECOR + "-:") else before)
        if not item_text:
            rejected.append(f"plan line {raw.strip()!r} has no subtask text")
            continue
        items.append(PlanItem(status=status, text=item_text, note=note))
    if not items:
        if unmarked:
            raise ProtocolError("<plan_list> has lines but none carries a [done]/[current]/[pending] status")
        return None
    if unmarked:
        rejected.append(f"{unmarked} plan line(s) without a [status] ignored")
    return _one_current(items, rejected)


def _one_current(items: list[PlanItem], rejected: list[str]) -> PlanList:
    """Exactly one [current] unless all is done: later extra ones wait, a missing one is promoted."""
    seen = False
    fixed: list[PlanItem] = []
    for item in items:
        if item.status == "current":
            if seen:
                rejected.append(f"second [current] {item.text!r} demoted to [pending]")
                item = item.model_copy(update={"status": "pending"})
            seen = True
        fixed.append(item)
    if not seen:
        for i, item in enumerate(fixed):
            if item.status == "pending":
                fixed[i] = item.model_copy(update={"status": "current"})
                break
    return PlanList(items=fixed)


# --------------------------------------------------------------------------------------------
# memory operations

_OP_WORDS: dict[str, OpType] = {
    "QUERY": "QUERY", "READ": "QUERY", "SEARCH": "QUERY", "RETRIEVE": "QUERY", "GET": "QUERY",
    "CREATE": "CREATE", "ADD": "CREATE", "INSERT": "CREATE", "WRITE": "CREATE", "NEW": "CREATE",
    "UPDATE": "UPDATE", "MODIFY": "UPDATE", "EDIT": "UPDATE", "CHANGE": "UPDATE",
    "DELETE": "DELETE", "REMOVE": "DELETE", "DROP": "DELETE",
}  # fmt: skip
_INT = re.compile(r"\d+")
_IMAGE_REF = re.compile(r"(?:img|images?|frames?|#)\s*[#_\-:]?\s*0*(\d+)", re.IGNORECASE)


def normalize_tags(raw: str | Iterable[str] | None) -> list[str]:
    """Tags as the store keeps them: lowercase snake_case, no empties, no duplicates, order kept.

    Accepts "a, b", one per line, `["a", "b"]`, `<tag>a</tag><tag>b</tag>`, or a list.
    "left box" and "Left-Box" are the same tag `left_box`, so retrieval does not hinge on spelling.
    """
    if raw is None:
        return []
    parts = _split_tags(_decode(raw)) if isinstance(raw, str) else [str(p) for p in raw]
    out: list[str] = []
    for part in parts:
        tag = re.sub(r"[\s\-]+", "_", part.strip().strip("[]()'\"`#*.:;").strip().lower())
        tag = re.sub(r"_+", "_", tag).strip("_")
        if tag and tag not in _NULLISH and tag not in out:
            out.append(tag)
    return out


def _split_tags(raw: str) -> list[str]:
    inner = re.findall(r"<\s*tag\b[^<>]*>(.*?)<\s*/\s*tag\s*>", raw, _F)
    if inner:
        return inner
    stripped = raw.strip()
    if stripped.startswith("["):
        loaded = _load_jsonish(stripped)
        if isinstance(loaded, list):
            return [str(x) for x in loaded]
        stripped = stripped.strip("[]")
    if re.search(r"[,;\n|]", stripped):
        return re.split(r"[,;\n|]", stripped)
    words = stripped.split()
    if len(words) > 1 and all("_" in w for w in words):
        return words  # "left_box red_ball": space-separated snake tags
    return [stripped]


def _parse_int(value: str | None) -> int | None:
    """ "3", "#3", "id 3", "record_3" → 3; nothing numeric → None."""
    if _is_nullish(value):
        return None
    m = _INT.search(value or "")
    return int(m.group(0)) if m else None


def _parse_image(value: str | None, where: str, rejected: list[str]) -> int | None:
    """ "2", "IMG#2", "image 2", "frame_2.jpg" → 2; "none" → None.

    A number named as an image ("IMG#2 (wrist view at step 140)") beats other numbers. One image per
    record, as the prototype kept: with several indices the last one wins.
    """
    if _is_nullish(value):
        return None
    named = [int(x) for x in _IMAGE_REF.findall(value or "")]
    found = named or [int(x) for x in _INT.findall(value or "")]
    if not found or found[-1] < 1:
        rejected.append(f"{where}: image_path {_squash(value or '')!r} is not a 1-based image index; ignored")
        return None
    return found[-1]


def _parse_operation(body: str, n: int, rejected: list[str]) -> MemoryOperation | None:
    type_raw: str | None = None
    op_type: OpType | None = None
    for m in _FIELD_RE["type"].finditer(body):  # the first <type> naming an operation (not a data type)
        type_raw = m.group(1) if type_raw is None else type_raw
        words = re.findall(r"[A-Za-z]+", _decode(m.group(1)))
        if op_type := next((_OP_WORDS[w.upper()] for w in words if w.upper() in _OP_WORDS), None):
            break
    where = f"operation {n}" + (f" ({op_type})" if op_type else "")
    if op_type is None:
        shown = _squash(type_raw) if type_raw is not None else "missing"
        rejected.append(f"{where}: unknown or missing <type> ({shown!r}); skipped")
        return None
    query = _field(body, "query")
    query = None if _is_nullish(query) else _squash(query or "")
    tags = normalize_tags(None if _is_nullish(_field(body, "tags")) else _field(body, "tags"))
    text = _field(body, "text")
    if text is None:
        text = _field(body, "value")
    text = None if _is_nullish(text) else _squash(text or "")
    reason = _field(body, "reason")
    reason = None if _is_nullish(reason) else _squash(reason or "")
    id_raw = _field(body, "id")
    record_id = _parse_int(id_raw)
    image = _parse_image(_field(body, "image"), where, rejected)

    problem = None
    if op_type == "QUERY":
        if not query and tags:
            query = ", ".join(tags)  # a model that put the search tags in <tags>
        if not query:
            problem = "QUERY without a <query>"
    elif op_type == "CREATE":
        if not tags and not text:
            problem = "CREATE without <tags> and <text>"
    elif record_id is None:
        problem = f"{op_type} without a numeric <id>" + (
            f" (got {_squash(id_raw)!r})" if not _is_nullish(id_raw) else ""
        )
    elif op_type == "UPDATE" and not tags and text is None and image is None:
        problem = "UPDATE that changes nothing (no <tags>, <text> or <image_path>)"
    if problem:
        rejected.append(f"{where}: {problem}; skipped")
        return None
    return MemoryOperation(
        type=op_type,
        query=query if op_type == "QUERY" else None,
        id=record_id if op_type in ("UPDATE", "DELETE") else None,
        tags=tags if op_type in ("CREATE", "UPDATE") else [],
        text=text if op_type in ("CREATE", "UPDATE") else None,
        image_index=image if op_type in ("CREATE", "UPDATE") else None,
        reason=reason,
    )


def _parse_operations(
    region: str, rejected: list[str], *, stop: re.Pattern[str] | None = None, can_truncate: bool
) -> list[MemoryOperation]:
    """Operations in `region`; one left open to the very end of the reply means it was cut off.

    An `<operation>` missing its close tag but followed by another one (or by
    `</memory_operations>`) is only sloppy, not truncated, and is read up to there.
    """
    blocks = _OPERATION.blocks(region, stop)
    ops: list[MemoryOperation] = []
    for n, block in enumerate(blocks, start=1):
        if can_truncate and not block.closed and block.end >= len(region.rstrip()):
            raise ProtocolError(f"truncated reply: <operation> {n} never closes")
        op = _parse_operation(block.content, n, rejected)
        if op is not None:
            ops.append(op)
    return ops


# --------------------------------------------------------------------------------------------
# Planner

_SECTION_STOP = re.compile(
    rf"{_MEMOPS.open.pattern}|{_PLAN.open.pattern}|{_SUMMARY.open.pattern}|{_MEMOPS.close.pattern}", _F
)


def parse_planner_reply(text: str) -> PlannerReply:
    """The Planner's `<summary>` / `<memory_operations>` / `<plan_list>` reply.

    Turn 1's empty plan list gives `plan=None`. Operations that cannot be applied (unknown type,
    UPDATE without an id...) are skipped and listed in `rejected`; `ProtocolError` is raised
    only for a truncated reply, a plan list without any status line, or text that is not the
    protocol at all.
    """
    cleaned = _clean(text)
    body = cleaned.text
    summary_block = _SUMMARY.last(body, stop=_SECTION_STOP)
    memops_block = _MEMOPS.last_lenient(body, stop=_SECTION_STOP)
    plan_block = _PLAN.last(body)
    rejected: list[str] = []
    if memops_block is not None:
        cut = _MEMOPS.truncated(memops_block, body)
        ops = _parse_operations(memops_block.content, rejected, can_truncate=cut)
        if cut:  # no operation was left open: the cut fell between operations
            raise ProtocolError("truncated reply: <memory_operations> never closes")
    else:  # bare <operation> elements without the wrapper
        ops = _parse_operations(body, rejected, stop=_SECTION_STOP, can_truncate=True)
    _check_not_cut(body)
    plan = _parse_plan(plan_block.content, rejected) if plan_block is not None else None
    if plan_block is None and memops_block is None and not ops and not rejected:
        hint = " (the reply is an unclosed <think> block)" if cleaned.unclosed_think else ""
        raise ProtocolError(f"not the protocol: no <plan_list> and no <memory_operations>{hint}")
    if plan is None and not ops and rejected:
        raise ProtocolError("nothing usable in the reply: " + "; ".join(rejected))
    summary = _decode(summary_block.content).strip() if summary_block is not None else ""
    return PlannerReply(summary=summary, operations=ops, plan=plan, raw=text, rejected=rejected)


def render_planner_reply(summary: str, operations: Sequence[MemoryOperation], plan: PlanList | None) -> str:
    """The canonical reply of the paper's template; `parse_planner_reply` reads it back unchanged."""
    parts = [f"<summary>\n{_escape(summary)}\n</summary>", "", "<memory_operations>"]
    for op in operations:
        parts.append("<operation>")
        parts.append(f"  <type>{op.type}</type>")
        if op.query is not None:
            parts.append(f"  <query>{_escape(op.query)}</query>")
        if op.id is not None:
            parts.append(f"  <id>{op.id}</id>")
        if op.tags:
            parts.append(f"  <tags>{_escape(', '.join(op.tags))}</tags>")
        if op.text is not None:
            parts.append(f"  <text>{_escape(op.text)}</text>")
        if op.image_index is not None:
            parts.append(f"  <image_path>{op.image_index}</image_path>")
        if op.reason is not None:
            parts.append(f"  <reason>{_escape(op.reason)}</reason>")
        parts.append("</operation>")
    parts += ["</memory_operations>", "", "<plan_list>"]
    if plan is not None:
        parts += [_escape(item.render()) for item in plan.items]
    parts.append("</plan_list>")
    return "\n".join(parts)


# --------------------------------------------------------------------------------------------
# transient baseline: one subtask at a time

_TRUE_WORDS = {"true", "yes", "1", "done", "complete", "completed", "y"}
_FALSE_WORDS = {"false", "no", "0", "not_done", "incomplete", "n", "not done"}
_COMPLETE_TEXT = "task complete"


def parse_transient_reply(text: str) -> PlannerReply:
    """The transient baseline's `<subtask>...</subtask><is_complete>false</is_complete>`.

    Complete → a finished one-line plan (so the runtime's "plan complete" test works unchanged);
    otherwise a one-line plan whose only item is current. A missing `<is_complete>` means not
    complete: a model that names a next subtask is not declaring the task over.
    """
    cleaned = _clean(text)
    body = cleaned.text
    subtask_block = _SUBTASK.last(body)
    complete_block = _IS_COMPLETE.last(body)
    summary_block = _SUMMARY.last(body, stop=_SUBTASK.open)
    _check_not_cut(body)
    complete = False
    if complete_block is not None:
        word = _decode(complete_block.content).strip().strip("'\"`*.").lower()
        if word in _TRUE_WORDS:
            complete = True
        elif word not in _FALSE_WORDS:
            raise ProtocolError(f"<is_complete> is neither true nor false: {word[:40]!r}")
    subtask, note = clean_subtask_text(subtask_block.content) if subtask_block is not None else ("", None)
    if _is_nullish(subtask):
        subtask, note = "", None
    if not complete and not subtask:
        if subtask_block is None:
            hint = " (the reply is an unclosed <think> block)" if cleaned.unclosed_think else ""
            raise ProtocolError(f"not the protocol: no <subtask> in the reply{hint}")
        raise ProtocolError("empty <subtask> while <is_complete> is false")
    status: PlanStatus = "done" if complete else "current"
    plan = PlanList(items=[PlanItem(status=status, text=subtask or _COMPLETE_TEXT, note=note)])
    summary = _decode(summary_block.content).strip() if summary_block is not None else ""
    return PlannerReply(summary=summary, plan=plan, raw=text)


def render_transient_reply(subtask: str, complete: bool) -> str:
    return (
        f"<subtask>{_escape(subtask)}</subtask>\n<is_complete>{'true' if complete else 'false'}</is_complete>"
    )


# --------------------------------------------------------------------------------------------
# flat-memory baseline (MemER-like): JSON

_DONE_ACTIONS = {"done", "task complete", "task completed", "task done", "complete", "completed",
                 "finished", "task finished", "all done", "stop"}  # fmt: skip
_TRAILING_COMMA = re.compile(r",\s*([}\]])")


def _load_jsonish(raw: str) -> Any:
    """JSON as models write it: strict first, then without trailing commas, then Python-literal style."""
    try:
        return json.loads(raw)
    except ValueError:
        pass
    relaxed = _TRAILING_COMMA.sub(r"\1", raw)
    try:
        return json.loads(relaxed)
    except ValueError:
        pass
    pythonic = re.sub(r"\btrue\b", "True", relaxed)
    pythonic = re.sub(r"\bfalse\b", "False", pythonic)
    pythonic = re.sub(r"\bnull\b", "None", pythonic)
    try:
        return ast.literal_eval(pythonic)
    except (ValueError, SyntaxError, MemoryError, RecursionError):
        return None


_ACTION_KEYS = ("action", "subtask")
_MAX_JSON_TRIES = 12  # braces tried from each end: bounds the work on a long, brace-heavy reply
_ACTION_RE = re.compile(r"[\"']?(?:action|subtask)[\"']?\s*:\s*[\"'](.*?)[\"']\s*(?:,|\}|$)", _F)
_FRAMES_RE = re.compile(r"[\"']?(?:keyframe_positions|keyframes)[\"']?\s*:\s*\[([^\]]*)\]", _F)


def _json_object(body: str) -> dict[str, Any] | None:
    """The first `{...}` in the text that loads as an object with an action (prose around is fine).

    When nothing loads (an unescaped quote inside the action) the two fields are read by pattern.
    """
    starts = [m.start() for m in re.finditer(r"\{", body)][:_MAX_JSON_TRIES]
    ends = [m.start() for m in re.finditer(r"\}", body)][-_MAX_JSON_TRIES:]
    for start in starts:
        for end in reversed(ends):
            if end <= start:
                break
            loaded = _load_jsonish(body[start : end + 1])
            if isinstance(loaded, dict) and any(str(k).lower() in _ACTION_KEYS for k in loaded):
                return loaded
    if action := _ACTION_RE.search(body):
        frames = _FRAMES_RE.search(body)
        return {"action": action.group(1), "keyframe_positions": frames.group(1) if frames else []}
    return None


def parse_flat_reply(text: str) -> PlannerReply:
    """The flat-memory baseline's `{"action": ..., "keyframe_positions": [...]}`.

    `action` is the next subtask, or "DONE" when the task is over; keyframe positions are
    1-based indices into the request's recent frames.
    """
    cleaned = _clean(text)
    data = _json_object(cleaned.text)
    if data is None:
        raise ProtocolError('not the protocol: no JSON object with an "action" in the reply')
    lowered = {str(k).lower(): v for k, v in data.items()}
    action = lowered.get("action", lowered.get("subtask"))
    if not isinstance(action, str) or not action.strip():
        raise ProtocolError('the JSON reply has no "action" string')
    raw_frames = lowered.get("keyframe_positions", lowered.get("keyframes", []))
    if isinstance(raw_frames, str):
        raw_frames = _INT.findall(raw_frames)
    elif isinstance(raw_frames, int | float):
        raw_frames = [raw_frames]
    elif not isinstance(raw_frames, list):
        raise ProtocolError(f'"keyframe_positions" is not a list: {raw_frames!r}')
    keyframes: list[int] = []
    rejected: list[str] = []
    for value in raw_frames:
        found = _INT.findall(str(value))
        index = int(found[0]) if found else 0
        if index < 1:
            rejected.append(f"keyframe position {value!r} is not a 1-based index; ignored")
        elif index not in keyframes:
            keyframes.append(index)
    subtask, note = clean_subtask_text(action)
    if subtask.lower() in _DONE_ACTIONS or not subtask:
        plan = PlanList(items=[PlanItem(status="done", text=_COMPLETE_TEXT)])
    else:
        plan = PlanList(items=[PlanItem(status="current", text=subtask, note=note)])
    return PlannerReply(plan=plan, keyframes=keyframes, raw=text, rejected=rejected)


def render_flat_reply(action: str, keyframes: Sequence[int]) -> str:
    return json.dumps({"action": action, "keyframe_positions": list(keyframes)})
