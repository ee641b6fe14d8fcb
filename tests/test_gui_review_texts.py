"""The review of a recording without Qt: every file of the fixtures corpus gets its expected
verdict kind, said in plain words with a next step and never in HDF5's; the run's description
and parameters (with the operator's changes marked); which records are compared with the model."""

import json
import math
from dataclasses import dataclass
from pathlib import Path

import pytest

from analysis import Model, Parameters
from app.gui import presenter as say
from app.gui.review import MIN_COMPARED_DECAY_S, RunDescription, load_review
from daq.acquisition import Acquisition, AcquisitionSettings
from daq.channels import load_channel_map
from daq.reader import Recording, VerdictKind
from daq.recording import RecordingWriter, RunMetadata
from daq.simulated import SimulatedBench

FIXTURES = Path(__file__).resolve().parent.parent / "fixtures"
RECORDINGS = FIXTURES / "recordings"
EXPECTED = json.loads((FIXTURES / "expected.json").read_text())
RAW = ("OSError", "RuntimeError", "KeyError", "ValueError", "Traceback", "synchronously",
       "Can't", "Unable to", "checksum", "filter returned", "heap", "-byte string", "Errno")
"""What HDF5 or Python say, never the operator's words."""
UNREADABLE = {"corrupt", "truncated", "not a recording", "newer format", "missing"}


def raw_text(text: str) -> list[str]:
    return [word for word in RAW if word in text]


@pytest.mark.parametrize("name", sorted(EXPECTED))
def test_every_fixture_is_reviewed_in_its_verdict_kind_without_raw_text(name):
    review = load_review(RECORDINGS / name)
    assert review.kind.value == EXPECTED[name]
    html = say.review_html(review)
    message, error = say.review_message(review)
    assert f"&nbsp;{EXPECTED[name]}&nbsp;" in html
    assert raw_text(html) == [] and raw_text(message) == [], (name, html, message)
    assert error == (EXPECTED[name] in UNREADABLE)
    if EXPECTED[name] in UNREADABLE:  # nothing but the verdict: no data, nothing to plot
        assert review.run is None and review.decay is None and "cannot open it" in html
        assert "cannot be opened" in say.nothing_to_plot(review)
    else:
        assert review.run is not None and review.decay is not None


def test_each_verdict_kind_has_a_plain_sentence_with_a_next_step():
    assert set(say.VERDICT_SENTENCES) == set(VerdictKind)
    for kind, sentence in say.VERDICT_SENTENCES.items():
        assert sentence.endswith(".") and raw_text(sentence) == [], kind
    assert "Copy it again from the bench PC" in say.VERDICT_SENTENCES[VerdictKind.TRUNCATED]
    assert "Update cdpr-bench" in say.VERDICT_SENTENCES[VerdictKind.NEWER_FORMAT]
    assert "repeat this repetition" in say.VERDICT_SENTENCES[VerdictKind.FAILED]


def test_a_damaged_file_is_said_in_plain_words_and_its_hdf5_text_is_kept_out():
    review = load_review(RECORDINGS / "flip_data.h5")
    assert "filter returned failure" in review.verdict  # what validate says, for the log
    html = say.review_html(review)
    assert "corrupt" in html and "Copy it again" in html and "filter" not in html
    string = load_review(RECORDINGS / "flip_string_length.h5")
    assert "4278190084" not in say.review_html(string)
    assert "4278190084" not in say.review_message(string)[0]


def test_a_truncated_copy_keeps_the_validators_own_detail():
    html = say.review_html(load_review(RECORDINGS / "killed_truncated.h5"))
    assert "ends early" in html and "155979 bytes on disk" in html


@pytest.mark.parametrize(("name", "problem"), [
    ("negative_k_a.h5", "parameter 'k_a' = -5.0 is out of range"),
    ("unknown_model.h5", "unknown model 'xyz'"),
])
def test_invalid_metadata_is_shown_with_its_problem_and_its_decay(name, problem):
    review = load_review(RECORDINGS / name)
    html = say.review_html(review)
    assert "invalid metadata" in html and problem in html
    assert review.decay is not None and review.decay.t.size > 100  # the data are shown
    assert review.comparison is None and review.measured is None
    assert "neither timed nor compared with the model" in html


def test_a_failed_record_is_not_compared_with_the_model():
    # it failed 0.3 s after its release: its tail is no equilibrium (+35.86 mm "release")
    review = load_review(RECORDINGS / "failed.h5")
    assert review.kind is VerdictKind.FAILED
    assert review.comparison is None and review.measured is None
    html = say.review_html(review)
    assert "release (+" not in html and "settling 284" not in html
    assert "failed 0.3 s after the release" in html and "not compared with the model" in html
    assert "device PXI1Slot2 cannot be accessed" in html  # the fault, in the validator's line
    assert review.decay.z_eq == 0.0  # drawn about the zero taken at rest
    assert say.review_plot_title(review).endswith("not compared with the model")


@pytest.mark.parametrize("name", ["killed.h5", "tmd.h5"])
def test_a_short_record_is_not_compared_with_the_model(name):
    review = load_review(RECORDINGS / name)
    assert review.decay.t[-1] < MIN_COMPARED_DECAY_S
    assert review.comparison is None and review.measured is None
    assert "too short to analyse" in say.review_html(review)


@pytest.fixture(scope="module")
def long_record(tmp_path_factory):
    """A complete 30 s TMD decay from the simulated bench's +30 mm release, its description
    full of characters that HTML would swallow."""
    path = tmp_path_factory.mktemp("review") / "tmd_rep1.h5"
    channels = load_channel_map()

    def writer(device):
        meta = RunMetadata(software_version="test", device=device, model=Model.TMD,
                           parameters=Parameters(k_a=20.0), title="TMD, k_a < 25 N/m",
                           protocol_name="tmd", protocol_text="[release]",
                           operator="A. <Operator>", note="k_a & m_a: see <log>")
        return RecordingWriter.create(path, channels, meta)

    Acquisition(SimulatedBench(Model.TMD, Parameters(k_a=20.0), speed=math.inf, seed=3),
                channels, writer, AcquisitionSettings(max_duration_s=30.0)).run()
    return path


def test_a_long_complete_record_is_compared_from_its_measured_release(long_record):
    review = load_review(long_record)
    assert review.kind is VerdictKind.COMPLETE and review.analysis_note == ""
    c = review.comparison
    assert c is not None and c.release_displacement_m == pytest.approx(0.030, abs=5e-4)
    assert c.rms_residual_m < 1e-4  # the bench is the model: the curves agree
    html = say.review_html(review)
    assert "<b>settling</b> (5% band): not settled in the record" in html  # 30 s of ~360 s
    assert f"from the measured release ({c.release_displacement_m * 1e3:+.2f} mm)" in html


def test_the_description_is_shown_escaped(long_record):
    html = say.review_html(load_review(long_record))
    assert "<b>protocol</b> tmd; <b>title</b> TMD, k_a &lt; 25 N/m" in html
    assert "<b>operator</b> A. &lt;Operator&gt;" in html
    assert "<b>note</b> k_a &amp; m_a: see &lt;log&gt;" in html
    assert "k_a = 20 N/m" in html


@dataclass(frozen=True)
class Change:
    """A parameter change as ``Recording.adjustments`` lists it (``daq.adjustment``)."""

    name: str
    protocol_value: float
    value: float

    def describe(self) -> str:
        return f"{self.name} = {self.value:g} N/m (protocol: {self.protocol_value:g} N/m)"


def test_the_operators_changes_are_marked_where_the_reader_lists_them(long_record,
                                                                       monkeypatch):
    without = say.review_html(load_review(long_record))
    if not hasattr(Recording, "adjustments"):  # until the reader lists them
        assert "changes from the protocol: not listed in the file" in without
    monkeypatch.setattr(Recording, "adjustments",
                        property(lambda rec: [Change("k_a", 12.0, 20.0)]), raising=False)
    review = load_review(long_record)
    assert [a.name for a in review.run.adjustments] == ["k_a"]
    html = say.review_html(review)
    assert "<b>k_a = 20 N/m (protocol: 12 N/m)</b>" in html
    assert "1 changed from the protocol (in bold)" in html
    assert "m_a = 0.067 kg" in html  # the others as recorded, unmarked
    monkeypatch.setattr(Recording, "adjustments", property(lambda rec: []), raising=False)
    assert "no changes from the protocol" in say.review_html(load_review(long_record))


def test_parameters_a_refused_set_does_not_list():
    run = RunDescription(protocol_name="", title="", model=None, parameters=None,
                         adjustments=None, operator="", note="", start_time="",
                         status_message="")
    assert say.review_parameters(run) == ["<b>parameters</b>: not a valid set (see the verdict)"]


def test_the_review_says_the_checklist_the_run_started_with():
    from daq.checklist import Checklist, ChecklistItem, ItemState

    ok = ChecklistItem("pretension", ItemState.OK, "all four within ±2.5 %")
    red = ChecklistItem("at rest", ItemState.NOT_OK, "z1 SD 142.0 µm (at most 5 µm) <moving>")
    anyway = Checklist((ok, red), started_anyway=True)
    line = say.review_checklist(anyway)
    assert line.startswith("<b>pre-run checklist</b> 1 not ok, <b>started anyway</b>: ")
    assert "pretension ok" in line and "&lt;moving&gt;" in line and "all four" not in line
    assert say.review_checklist(Checklist((ok,))).startswith("<b>pre-run checklist</b> all ok")
    assert "none in the file" in say.review_checklist(None)
    html = say.review_html(load_review(RECORDINGS / "tmd.h5"))  # a `run` fixture, or none
    assert "<b>pre-run checklist</b>" in html
