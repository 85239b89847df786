"""The online loop's decision records: one JSON layout, written and read in one place."""

import json

from skillcell.planning.records import StepRecord

DECISION = {"node": "Pi_St", "chosen": {"from": "<start>", "skill": "Pi_St", "mode": 0,
                                        "free": {"target": [0.1, 0.2, 0.0]}},
            "decided_by": "letter", "threshold": 1e-4, "alternatives": [], "recovery": None,
            "excluded": [], "t_ms": 1.5}

# as the loop wrote them before its records were typed: the decision, then what happened
WRITTEN = [
    {**DECISION, "been_here": [["<start>", "Pi_St", 0]], "no_progress": ["Pi_St"],
     "stage_relaxed": [["<start>", "Re_St", 1]], "goal_met": "the goal test passes"},
    {**DECISION, "target_moved": {"reason": "taken", "from": {"target": [0.1, 0.2, 0.0]},
                                  "to": {"target": [0.2, 0.2, 0.0]}},
     "unreachable": "no reference reached"},
    {**DECISION, "latency_ms": {"total": 200.0, "settle": 10.0}, "latency_calls": {"ik": 3},
     "settle_s": 0.0, "off_effect": {"letter": "4.0 cm off"}, "no_change": True},
    {**DECISION, "goal_not_met": "letter is 13 deg from its goal yaw"},
    {**DECISION, "refused": "the target is taken"},
    {**DECISION, "not_started": "no frame"},
]


def test_a_record_written_before_reads_back_as_the_same_json():
    for d in WRITTEN:
        assert json.dumps(StepRecord.from_dict(d).to_dict()) == json.dumps(d)


def test_only_what_happened_is_written_and_a_zero_settle_did_happen():
    record = StepRecord(dict(DECISION), settle_s=0.0)
    assert record.to_dict() == {**DECISION, "settle_s": 0.0}
    assert StepRecord(dict(DECISION)).to_dict() == DECISION


def test_the_fields_are_written_in_one_order_whichever_was_set_first():
    record = StepRecord(dict(DECISION))
    record.goal_met, record.no_change, record.refused = "met", True, "no"
    assert list(record.to_dict())[len(DECISION):] == ["refused", "no_change", "goal_met"]
    assert StepRecord.from_dict(record.to_dict()) == record
