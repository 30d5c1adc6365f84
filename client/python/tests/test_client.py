"""The Python package against a real robopt-server: ask and tell, optimize with several
workers, categoricals, errors by status code, auth, and the quickstart of docs/python.md
exactly as written."""

import re
import threading
import time
from pathlib import Path

import pytest

import robopt

DOCS = Path(__file__).resolve().parents[3] / "docs" / "python.md"


def bowl(params):
    return (params["x"] - 0.3) ** 2 + (params["y"] + 0.2) ** 2


def test_ask_and_tell_store_the_outcome_once(server):
    client = robopt.Client(server)
    study = client.create_study(
        "ask-tell", [robopt.Float("x", -1, 1), robopt.Float("y", -1, 1)], strategy="sobol"
    )
    trial = study.ask(worker_id="w1")
    assert set(trial.params) == {"x", "y"} and trial.state == "PENDING"
    # Asking again without telling gives the same trial back (affinity).
    assert study.ask(worker_id="w1").id == trial.id
    told = study.tell(trial, value=bowl(trial.params))
    assert told.state == "COMPLETED" and told.value == pytest.approx(bowl(trial.params))
    # A retried report (say, after a lost reply) is answered with the stored outcome.
    assert study.tell(trial, value=bowl(trial.params)).id == trial.id
    with pytest.raises(robopt.AlreadyExists):
        study.tell(trial, value=123.0)
    failed = study.ask(worker_id="w1")
    assert study.tell(failed, failure="robot fell over").state == "FAILED"
    states = [t.state for t in study.trials()]
    assert states == ["COMPLETED", "FAILED"]
    assert [t.id for t in study.trials(states=["failed"])] == [failed.id]
    # Creating it again with the same spec returns it; another spec is a conflict.
    assert client.create_study(
        "ask-tell", [robopt.Float("x", -1, 1), robopt.Float("y", -1, 1)], strategy="sobol"
    ).name == "ask-tell"
    with pytest.raises(robopt.AlreadyExists):
        client.create_study("ask-tell", [robopt.Float("x", 0, 1)], strategy="sobol")


def test_trials_say_where_the_model_placed_them(server):
    client = robopt.Client(server)
    study = client.create_study("placed", [robopt.Float("x", -1, 1), robopt.Float("y", -1, 1)])
    ran = study.ask(worker_id="w1")
    assert ran.model_input == ""
    executed = {"x": ran.params["x"] + 0.01, "y": ran.params["y"]}
    assert study.tell(ran, value=bowl(executed), executed=executed).model_input == "executed"
    blind = study.ask(worker_id="w1")
    assert study.tell(blind, value=bowl(blind.params)).model_input == "intended"
    assert [t.model_input for t in study.trials()] == ["executed", "intended"]


def test_optimize_runs_concurrent_workers_and_recommends(server):
    client = robopt.Client(server)
    study = client.create_study(
        "optimize",
        [robopt.Float("x", -1, 1), robopt.Float("y", -1, 1), robopt.Int("n", 1, 4)],
        input_noise=0.01,
        seed=3,
    )
    workers = set()
    lock = threading.Lock()

    def objective(params):
        with lock:
            workers.add(threading.current_thread().name)
        assert isinstance(params["n"], int)
        if params["n"] == 4 and params["x"] > 0.9:
            raise RuntimeError("unsafe gain")
        return bowl(params) + 0.1 * params["n"]

    study.optimize(objective, n_trials=24, n_workers=3, show_progress=False)
    trials = study.trials()
    assert len(trials) == 24 and len(workers) == 3
    assert {t.state for t in trials} <= {"COMPLETED", "FAILED"}
    assert all("unsafe gain" in t.failure_reason for t in trials if t.state == "FAILED")
    rec = study.recommendation()
    assert rec.method == "robust_incumbent" and rec.robust_std_dev is not None
    best = min(t.value for t in trials if t.value is not None)
    assert rec.observed_value <= best + 0.5
    assert isinstance(rec.params["n"], int)
    # The server kept the answer of every fit: completed counts grow, the last is the
    # current answer. A fit's entry lands just after its answer search, so the newest may
    # trail the answer above for a moment.
    deadline = time.monotonic() + 60
    history = study.recommendation_history()
    while (not history or history[-1][1] != rec) and time.monotonic() < deadline:
        time.sleep(0.05)
        history = study.recommendation_history()
    assert history, "fits ran, so the history has snapshots"
    counts = [completed for completed, _ in history]
    assert counts == sorted(counts) and counts[-1] <= 24
    assert all(r.robust_value is not None for _, r in history)
    assert history[-1][1] == rec == study.recommendation()


def test_trials_dataframe_has_a_column_per_parameter(server):
    study = robopt.Client(server).create_study(
        "frame", [robopt.Float("x", 0, 1), robopt.Categorical("c", ["a", "b"])], strategy="sobol"
    )
    study.optimize(lambda p: p["x"] + (p["c"] == "b"), n_trials=5, show_progress=False)
    frame = study.trials_dataframe()
    assert list(frame["id"]) == [1, 2, 3, 4, 5]
    assert {"params_x", "params_c", "value", "state"} <= set(frame.columns)
    assert set(frame["params_c"]) <= {"a", "b"} and (frame["state"] == "COMPLETED").all()


def test_categorical_parameters_come_back_by_name(server):
    study = robopt.Client(server).create_study(
        "categorical",
        [robopt.Float("x", 0, 1), robopt.Categorical("gait", ["walk", "trot", "gallop"])],
        input_noise=0.02,
    )
    assert list(study.spec.algorithm.input_noise) == [0.02, 0.0]
    study.add_trials([{"params": {"x": 0.3, "gait": "trot"}, "value": 0.0}])
    study.optimize(
        lambda p: (p["x"] - 0.3) ** 2 + {"walk": 0.5, "trot": 0.0, "gallop": 1.0}[p["gait"]],
        n_trials=14,
        show_progress=False,
    )
    gaits = {t.params["gait"] for t in study.trials()}
    assert gaits == {"walk", "trot", "gallop"}
    assert study.recommendation().params["gait"] == "trot"


def test_errors_are_exceptions_named_after_their_status_codes(server):
    client = robopt.Client(server)
    with pytest.raises(robopt.NotFound):
        client.study("no-such-study")
    with pytest.raises(robopt.InvalidArgument) as bad:
        client.create_study("bad name", [robopt.Float("x", 1, 0)])
    assert "spec.name" in bad.value.message and "spec.parameters[0].double" in bad.value.message
    assert str(bad.value).startswith("INVALID_ARGUMENT: ")
    study = client.create_study("errors", [robopt.Float("x", 0, 1)], strategy="sobol")
    with pytest.raises(robopt.FailedPrecondition):
        study.recommendation()
    with pytest.raises(robopt.InvalidArgument):
        study.tell(study.ask(), value=float("nan"))
    with pytest.raises(robopt.InvalidArgument):
        client.create_study("s", [robopt.Float("x", 0, 1)], strategy="cma-es")
    assert client.delete_study("errors") == 1
    assert isinstance(robopt.Unavailable("x"), robopt.RoboptError)


def test_the_bearer_token_is_sent(secured_server):
    with pytest.raises(robopt.Unauthenticated):
        robopt.Client(secured_server).studies()
    with pytest.raises(robopt.Unauthenticated):
        robopt.Client(secured_server, token="wrong").studies()
    assert robopt.Client(secured_server, token="s3cret").studies() == []


def test_the_quickstart_in_the_docs_runs_as_written(server, capsys):
    blocks = re.findall(r"```python\n(.*?)```", DOCS.read_text(), re.S)
    assert blocks, "docs/python.md has no python block"
    quickstart = blocks[0].replace('"127.0.0.1:50051"', repr(server))
    assert len(quickstart.strip().splitlines()) <= 12
    exec(compile(quickstart, str(DOCS), "exec"), {})
    out = capsys.readouterr().out
    assert "kp" in out and "gait" in out
