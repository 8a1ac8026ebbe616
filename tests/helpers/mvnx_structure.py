"""The structure of an MVNX file, and the check that a synthetic one has a real export's."""

from lxml import etree

from hps_core.io.mvnx import CHANNEL_ORDER

from . import real_file

REAL_EXPORT = "xsens_mvnx_full_body/Meri-020.mvnx"


def mvnx_structure(path) -> dict:
    """What a structural comparison needs: the element order, the labels, the frame types
    and attributes, and each channel's name and width (from the first normal frame)."""
    root = etree.parse(str(path)).getroot()
    q = "{http://www.xsens.com/mvn/mvnx}"
    local = lambda e: etree.QName(e).localname  # noqa: E731
    subject = root.find(q + "subject")
    frames = subject.find(q + "frames").findall(q + "frame")
    normal = [f for f in frames if f.get("type") == "normal"]
    return {
        "top": [local(e) for e in root],
        "subject": [local(e) for e in subject],
        "segments": [s.get("label") for s in subject.find(q + "segments")],
        "points": {s.get("label"): {p.get("label") for p in s.iter(q + "point")} for s in subject.find(q + "segments")},
        "sensors": [s.get("label") for s in subject.find(q + "sensors")],
        "joints": [
            (j.get("label"), j.findtext(q + "connector1"), j.findtext(q + "connector2"))
            for j in subject.find(q + "joints")
        ],
        "frame_types": [f.get("type") for f in frames],
        "frame_attributes": [set(f.attrib) for f in frames],
        "channels": [local(e) for e in normal[0]],
        "widths": {local(e): len(e.text.split()) for e in normal[0]},
    }


def assert_structure_of_a_real_export(path) -> None:
    """``path`` (an MVNX 4 file we wrote) has the structure of the real Xsens export in
    ../shared/data/real: the same segments, sensors, joints and points, the calibration
    frames first, and every channel of the real export in its order with its widths, plus
    version 4's footContacts and sensorFreeAcceleration."""
    real = mvnx_structure(real_file(REAL_EXPORT))
    synth = mvnx_structure(path)

    def in_order(part, whole):
        it = iter(whole)
        return all(x in it for x in part)

    assert synth["top"] == [t for t in real["top"] if t != "securityCode"] == ["mvn", "comment", "subject"]
    assert in_order(real["subject"], synth["subject"])  # v4 adds ergonomicJointAngles, footContactDefinition
    assert synth["segments"] == real["segments"] and len(synth["segments"]) == 23
    assert synth["sensors"] == real["sensors"] and len(synth["sensors"]) == 17
    assert synth["joints"] == real["joints"] and len(synth["joints"]) == 22
    for seg, labels in synth["points"].items():
        assert labels and labels <= real["points"][seg]
    # Calibration frames first (the real ones, in their order), then normal frames.
    assert synth["frame_types"][:2] == real["frame_types"][:2] == ["npose", "tpose"]
    assert set(synth["frame_types"][2:]) == {"normal"}
    assert all(a == real["frame_attributes"][-1] for a in synth["frame_attributes"])
    # Every channel of the real export, in its order, with its widths; v4's own ones besides.
    assert in_order(real["channels"], synth["channels"])
    assert set(synth["channels"]) - set(real["channels"]) == {"footContacts", "sensorFreeAcceleration"}
    for name, width in real["widths"].items():
        assert synth["widths"][name] == width, name
    assert synth["widths"]["footContacts"] == 4 and synth["widths"]["sensorFreeAcceleration"] == 17 * 3
    assert synth["channels"] == [n for n in CHANNEL_ORDER if n in synth["channels"]]
