"""Issue 20, run files: every damage the fuzz run found, pinned one by one.

A run file with /scan, /secondary and /lower is damaged in one way and given to the commands
that read it. The contract (docs/input-validation.md, Run files): exit code 2 and one line on
stderr naming the file, the HDF5 path (where there is one) and what is wrong, the same in
every command; never a traceback. Each command runs in a child (tests/cli/_contained.py).
"""

from __future__ import annotations

import shutil

import h5py
import numpy as np
import pytest

from roa_cli.store.schema import text_dataset
from tests.cli import _damage as D
from tests.cli._contained import contained
from tests.cli.test_fuzz_contract import assert_contract
from tests.study.test_input_validation import BASE

#: the paper's scalar example (ex:scalarExample) on the small scan of BASE, two families
STUDY = BASE.replace("{a: 1, tau: 1}", "{tau: 1}").replace(
    "-a*x + 0.5*x(t - tau) - x**3", "-x - x(t - tau) + x**3").replace(
    "    phi: {x: p}\n", "    phi: {x: p}\n  - name: jump\n    params: [p]\n"
    "    phi: {x: p*at0(theta)}\n") + "sweep:\n  parameter: tau\n  values: [1]\n" + (
    "bifurcation:\n  parameter: tau\n  range: [0, 2]\n  equilibria: {box: {x: [-2, 2]}}\n")


def make_run(d):
    """(study, a whole run file with /scan, /secondary, /lower, /bifurcation (without
    orbits: tests/store/test_schema_groups.py damages those) and /sweep) in the directory d."""
    study, run = d / "s.yaml", d / "run.h5"
    study.write_text(STUDY)
    for args in (["scan", study, "-o", run, "--quiet", "--backend", "numpy"],
                 ["secondary", run, "--quiet", "--backend", "numpy", "--no-verify"],
                 ["lower", study, "-o", run, "--no-tune"],
                 ["bifurcate", study, "-o", run, "--no-orbits"],
                 ["sweep", study, "-o", run, "--quiet", "--backend", "numpy", "--no-secondary",
                  "--t-end", "2"]):
        out = contained([str(a) for a in args], seconds=120)
        assert out["code"] == 0, out
    return study, run


@pytest.fixture
def made(whole_run):
    return whole_run


def commands(study, path, good):
    """Every command that reads a run file, on ``path``."""
    s, p = str(study), str(path)
    return {"report": ["report", p], "compare": ["compare", p, str(good)],
            "check": ["check", p],
            "secondary": ["secondary", p, "--quiet", "--backend", "numpy", "--no-verify"],
            "scan -o": ["scan", s, "-o", p, "--quiet", "--backend", "numpy"],
            "scan -o --t-end 1": ["scan", s, "-o", p, "--quiet", "--backend", "numpy",
                                  "--t-end", "1"],
            "scan --resume": ["scan", s, "-o", p, "--quiet", "--backend", "numpy", "--resume"],
            "lower": ["lower", s, "-o", p, "--no-tune"],
            "sweep": ["sweep", s, "-o", p, "--quiet", "--backend", "numpy", "--no-secondary",
                      "--t-end", "2"],
            "test --run": ["test", s, "--phi", "x=0.1", "--run", p, "--backend", "numpy"]}


def refused(out: dict, path, *fragments) -> str:
    """Exit 2, one line naming the file and each fragment (the HDF5 path, what is wrong)."""
    assert_contract(out)
    assert out["code"] == 2, out
    line = [ln for ln in out["stderr"].splitlines() if ln.startswith("Error: ")][0]
    assert line.startswith(f"Error: {path}"), line
    for frag in fragments:
        assert frag in line, (frag, line)
    return line


def _text(p):
    p.write_text("not a run file\n")


def _empty_hdf5(p):
    p.unlink()
    h5py.File(p, "w").close()


def _no_study(p):
    D.delete(p, "study")


#: faults that every command must refuse alike: (name, damage, fragments of the line)
EVERYWHERE = [
    ("no schema attribute", lambda p: D.del_attr(p, "", "schema"),
     ("HDF5 path /", "not a roa run file (no 'schema' attribute)")),
    ("a foreign schema", lambda p: D.set_attr(p, "", "schema", "roa-run/9"),
     ("its schema is 'roa-run/9'; this roa reads roa-run/4",)),
    ("a text file", _text, ("not a", "HDF5")),
    ("an empty HDF5 file", _empty_hdf5, ("no 'schema' attribute",)),
    ("no /study", _no_study, ("HDF5 path /study", "missing")),
    ("truncated", lambda p: D.truncate(p, 0.5), ("damaged or truncated",)),
    ("32 bytes flipped in the first 8 KB", lambda p: D.flip(p, np.random.default_rng(1), 32,
                                                             8192), ("damaged",)),
]


@pytest.mark.parametrize("name,damage,fragments", EVERYWHERE, ids=[c[0] for c in EVERYWHERE])
def test_every_command_refuses_the_same_fault_alike(made, tmp_path, name, damage, fragments):
    study, good = made
    for cmd, args in commands(study, tmp_path / "bad.h5", good).items():
        bad = tmp_path / "bad.h5"
        shutil.copy(good, bad)
        damage(bad)
        refused(contained(args, seconds=60), bad, *fragments)


def _set(name):
    return f"/scan/constant{name}"


#: faults found on open, by the layout check: (name, damage, fragments)
LAYOUT = [
    ("traj/verdict deleted", lambda p: D.delete(p, "scan/constant/traj/verdict"),
     (_set("/traj/verdict"), "the dataset is missing")),
    ("a block of samples deleted", lambda p: D.delete(p, D.first_block(p, "scan/constant")),
     (_set("/pieces/block"), "names a block of samples/ that does not exist")),
    ("/study/source deleted", lambda p: D.delete(p, "study/source"),
     ("/study/source", "the dataset is missing")),
    ("R_hat as text", lambda p: D.set_attr(p, "scan", "R_hat", "text"),
     ("HDF5 path /scan:", "attribute 'R_hat' must be a number, found the text 'text'")),
    ("R_hat_T as text", lambda p: D.set_attr(p, "secondary", "R_hat_T", "x"),
     ("HDF5 path /secondary:", "attribute 'R_hat_T' must be a number")),
    ("codes as an integer", lambda p: D.set_attr(p, "scan/constant", "codes", 3),
     (_set(":"), "attribute 'codes' must be a list of texts, found int64 3")),
    ("quanta as text", lambda p: D.set_attr(p, "scan/constant", "quanta", "q"),
     (_set(":"), "attribute 'quanta'")),
    ("norm of another shape", lambda p: D.replace(p, "scan/constant/traj/norm",
                                                  np.zeros((3, 2))),
     (_set("/traj/norm"), "must be 1-D numbers, found float64 of shape (3, 2)")),
    ("verdict as text", lambda p: D.replace(p, "scan/constant/traj/verdict",
                                            np.array(["a"] * 3, dtype=object)),
     (_set("/traj/verdict"), "must be 1-D integers")),
    ("a short column", lambda p: D.replace(p, "scan/constant/traj/t_decided", np.zeros(1)),
     (_set("/traj"), "columns have different lengths")),
    ("a NaN norm", lambda p: D.set_values(p, "scan/constant/traj/norm", np.nan, 0),
     (_set("/traj/norm"), "row 0 is nan: a norm is a finite number >= 0")),
    ("a NaN r_min", lambda p: D.set_values(p, "scan/constant/traj/r_min", np.nan, 2),
     (_set("/traj/r_min"), "row 2 is nan: a minimum of norms is a number >= 0")),
    ("a k_min beyond the samples", lambda p: D.set_values(p, "scan/constant/traj/k_min",
                                                          10 ** 7, 1),
     (_set("/traj/k_min"), "row 1 is 10000000: not -1 or one of its")),
    ("a verdict outside the codes", lambda p: D.set_values(p, "scan/constant/traj/verdict",
                                                           99, 0),
     (_set("/traj/verdict"), "row 0 is 99, not an index into the 5 codes")),
    ("a piece pointing past the rows", lambda p: D.set_values(p, "scan/constant/pieces/traj",
                                                              10 ** 6, 0),
     (_set("/pieces/traj"), "piece 0: points at a row beyond the")),
    ("a piece reaching past its block", lambda p: D.set_values(
        p, "scan/constant/pieces/start", 10 ** 6, 0),
     (_set("/pieces/start"), "piece 0: reaches outside its block")),
    ("the stored study not UTF-8", lambda p: D.replace(
        p, "study/source", np.frombuffer(b"\xff\xfe" * 10, dtype="S1")),
     ("/study/source", "must be one text")),
]


# --------------------------------------------------------------------------- other groups

def _p(name):
    return ("HDF5 path /" + name,)


#: faults of /secondary, /lower, /bifurcation and /sweep found on open: (name, damage,
#: fragments of the line)
GROUPS = [
    ("secondary rows deleted", lambda p: D.delete(p, "secondary/families/jump/rows/r_min"),
     _p("secondary/families/jump/rows/r_min") + ("the dataset is missing",)),
    ("secondary r_min NaN", lambda p: D.set_values(
        p, "secondary/families/jump/rows/r_min", np.nan, 0),
     _p("secondary/families/jump/rows/r_min") + ("row 0 is nan: must be a number >= 0",)),
    ("secondary row out of range", lambda p: D.set_values(
        p, "secondary/families/jump/rows/row", 10 ** 6, 0),
     _p("secondary/families/jump/rows/row") + ("row 0 is 1000000: must be an index in 0..",)),
    ("secondary candidate row out of range", lambda p: D.set_values(
        p, "secondary/families/jump/candidates/row", 999, 1),
     _p("secondary/families/jump/candidates/row") + ("row 1 is 999: beyond the",)),
    ("secondary segment of another shape", lambda p: D.replace(
        p, "secondary/families/jump/segment/values", np.zeros((3, 4))),
     _p("secondary/families/jump/segment/values") + ("must be numbers of shape (J=",)),
    ("secondary candidate table deleted", lambda p: D.delete(
        p, "secondary/families/constant/candidates/c1"),
     _p("secondary/families/constant/candidates/c1") + ("the group is missing",)),
    ("secondary curve as text", lambda p: D.replace(
        p, "secondary/families/constant/curve/t", np.array(["a", "b"], dtype=object)),
     _p("secondary/families/constant/curve/t") + ("must be numbers",)),
    ("lower W1 of another shape", lambda p: D.replace(p, "lower/tuned/W1", np.zeros((2, 1))),
     _p("lower/tuned/W1") + ("must be numbers of shape (d, d), found float64 of shape "
                             "(2, 1)",)),
    ("lower gamma NaN", lambda p: D.set_values(p, "lower/identity/gamma", np.nan, 1),
     _p("lower/identity/gamma") + ("row 1 is nan",)),
    ("lower result not JSON", lambda p: (D.delete(p, "lower/result"), _text_ds(
        p, "lower/result", "{not json")), _p("lower/result") + ("is not a JSON object",)),
    ("lower tuned deleted", lambda p: D.delete(p, "lower/tuned"),
     _p("lower/tuned") + ("the group is missing",)),
    ("bifurcation hopf deleted", lambda p: D.delete(p, "bifurcation/hopf"),
     _p("bifurcation/hopf") + ("the group is missing",)),
    ("bifurcation a short column", lambda p: D.replace(p, "bifurcation/branch/unstable",
                                                       np.zeros(2, dtype="i4")),
     _p("bifurcation/branch/unstable") + ("must be integers of shape (P=",)),
    ("bifurcation NaN parameter", lambda p: D.set_values(p, "bifurcation/branch/parameter",
                                                         np.nan, 3),
     _p("bifurcation/branch/parameter") + ("row 3 is nan: must be finite",)),
    ("bifurcation stable out of range", lambda p: D.set_values(
        p, "bifurcation/equilibria/stable", 7, 0),
     _p("bifurcation/equilibria/stable") + ("row 0 is 7: must be 0, 1 or 2",)),
    ("bifurcation layout deleted", lambda p: D.del_attr(p, "bifurcation", "layout"),
     _p("bifurcation") + ("attribute 'layout' must be 'roa-bifurcation/1', found none",)),
    ("sweep status unknown", lambda p: _text_ds(p, "sweep/status", ["bounde"], replace=True),
     _p("sweep/status") + ("row 0 is 'bounde': must be one of bounded",)),
    ("sweep done 3", lambda p: D.set_values(p, "sweep/done", 3, 0),
     _p("sweep/done") + ("row 0 is 3: must be 0 or 1",)),
    ("sweep values as integers", lambda p: D.replace(p, "sweep/values", np.array([1])),
     _p("sweep/values") + ("must be numbers of shape (V,), found int64",)),
    ("sweep family deleted", lambda p: D.delete(p, "sweep/families/constant"),
     _p("sweep/families/constant") + ("the group is missing",)),
    ("sweep R_hat negative", lambda p: D.set_values(p, "sweep/R_hat", -1.0, 0),
     _p("sweep/R_hat") + ("row 0 is -1.0: must be >= 0 or NaN",)),
]


def _text_ds(p, name, data, replace=False):
    from roa_cli.store.schema import text_dataset

    with h5py.File(p, "r+") as f:
        if replace:
            del f[name]
        parent, _, leaf = name.rpartition("/")
        text_dataset(f[parent], leaf, data)


@pytest.mark.parametrize("name,damage,fragments", LAYOUT + GROUPS,
                         ids=[c[0] for c in LAYOUT + GROUPS])
def test_layout_faults_are_found_on_open(made, tmp_path, name, damage, fragments):
    study, good = made
    for cmd in ("report", "scan -o"):              # a reader and a writer
        bad = tmp_path / "bad.h5"
        shutil.copy(good, bad)
        damage(bad)
        refused(contained(commands(study, bad, good)[cmd], seconds=60), bad, *fragments)


def test_a_changed_stored_study_is_found(made, tmp_path):
    # a study text rewritten (with its CRC) that still loads: its hash is not the file's
    study, good = made
    bad = tmp_path / "bad.h5"
    shutil.copy(good, bad)
    with h5py.File(bad, "r+") as f:
        text = f["study/source"][()].decode()
        del f["study/source"]
        text_dataset(f["study"], "source", text.replace("t_end: 5", "t_end: 6"))
    refused(contained(["report", str(bad)]), bad, "/study/source",
            "does not match the file's study_hash")
    with h5py.File(bad, "r+") as f:
        del f["study/source"]
        text_dataset(f["study"], "source", text.replace("norm:", "nxrm:"))
    line = refused(contained(["report", str(bad)]), bad, "/study/source",
                   "the stored study does not load", "unknown key 'nxrm'")
    assert "s.yaml" not in line                  # not the user's (whole) study file


def test_a_damaged_chunk_is_one_line_when_it_is_read(made, tmp_path):
    # gzip fails on the samples a secondary run reads: one line with the file, not a
    # traceback; roa check names the block
    study, good = made
    bad = tmp_path / "bad.h5"
    shutil.copy(good, bad)
    with h5py.File(bad, "r") as f:
        blocks = sorted(f["scan/constant/samples"])
    for b in blocks:
        D.zero_chunk(bad, f"scan/constant/samples/{b}", 64)
    out = contained(commands(study, bad, good)["secondary"], seconds=60)
    refused(out, bad, "HDF5 path /scan/constant/samples/", "cannot be read")
    line = refused(contained(["check", str(bad)]), bad, "damaged")
    assert "/scan/constant: block" in line


def test_a_whole_file_passes_every_command(made, tmp_path):
    study, good = made
    for cmd, args in commands(study, tmp_path / "ok.h5", good).items():
        if cmd in ("scan --resume", "sweep", "scan -o --t-end 1"):
            continue        # nothing to resume; a sweep is a scan per value; other settings
        shutil.copy(good, tmp_path / "ok.h5")
        out = contained(args, seconds=120)
        assert out["code"] == 0, (cmd, out)


# --------------------------------------------------------------------------- checksums

#: datasets results are computed from, one byte flipped in their stored data (a chunk, with
#: its Fletcher32 checksum, or a text's bytes, with its crc32)
CHECKSUMMED = ["scan/constant/traj/verdict", "scan/constant/traj/t_decided",
               "scan/constant/traj/norm", "scan/constant/traj/r_min",
               "scan/constant/traj/k_min", "scan/constant/traj/n_samples",
               "scan/constant/traj/p", "scan/jump/pieces/start", "scan/jump/pieces/qexp",
               "scan/constant/rays/pass0/last_convergent",
               "secondary/families/jump/rows/r_min", "secondary/families/jump/candidates/norm",
               "secondary/families/jump/candidates/group",
               "secondary/families/jump/segment/values", "secondary/families/jump/curve/r",
               "lower/tuned/W0", "lower/tuned/gamma", "lower/result", "study/resolved",
               "bifurcation/branch/parameter", "bifurcation/equilibria/x",
               "bifurcation/branch/roots", "sweep/R_hat", "sweep/status",
               "sweep/families/constant/R_hat"]
#: the commands that read every one of them, tried on one dataset of each group
EVERY_READER = ("report", "compare", "check", "secondary", "scan -o", "scan --resume")
IN_EVERY_READER = ("scan/constant/traj/t_decided", "secondary/families/jump/rows/r_min",
                   "lower/result", "bifurcation/equilibria/x", "sweep/status")


@pytest.mark.parametrize("name", CHECKSUMMED)
def test_a_flipped_byte_in_a_result_table_is_found(made, tmp_path, name):
    study, good = made
    bad = tmp_path / "bad.h5"
    for cmd in EVERY_READER if name in IN_EVERY_READER else ("report", "scan -o"):
        shutil.copy(good, bad)
        what = D.flip_in(bad, name)
        assert what.startswith("flipped"), what
        refused(contained(commands(study, bad, good)[cmd], seconds=60), bad,
                f"HDF5 path /{name}:", "checksum")


def test_every_result_array_carries_a_checksum(made):
    # the layout of roa-run/4: what a writer of roa stores, it stores checksummed
    _, good = made
    with h5py.File(good, "r") as f:
        unchecked = []

        def visit(name, obj):
            if isinstance(obj, h5py.Dataset):
                vlen = h5py.check_string_dtype(obj.dtype) is not None
                if vlen and "crc32" not in obj.attrs and not name.endswith("traj/reason"):
                    unchecked.append(name)
                elif not vlen and obj.ndim and not obj.fletcher32 and "crc32" not in obj.attrs:
                    unchecked.append(name)
        f.visititems(visit)
    assert unchecked == []


def test_a_file_of_the_previous_schema_is_read_not_added_to(made, tmp_path):
    # roa-run/3: the same layout without checksums; readers read it, writers refuse it
    study, good = made
    old = tmp_path / "old.h5"
    with h5py.File(good, "r") as src, h5py.File(old, "w") as dst:
        for k, v in src.attrs.items():
            dst.attrs[k] = v
        dst.attrs["schema"] = "roa-run/3"

        def copy(name, obj):
            if isinstance(obj, h5py.Group):
                g = dst.require_group(name)
            else:
                grows = obj.maxshape[:1] == (None,)         # the tables stay extendable
                g = dst.create_dataset(name, data=obj[()], dtype=obj.dtype, **(
                    {"maxshape": obj.maxshape, "chunks": obj.chunks} if grows else {}))
            for k, v in obj.attrs.items():
                if k != "crc32":
                    g.attrs[k] = v
        src.visititems(copy)
    for cmd in ("report", "check", "compare"):
        out = contained(commands(study, old, good)[cmd], seconds=60)
        assert out["code"] == 0, (cmd, out)
    refused(contained(commands(study, old, good)["scan -o"], seconds=60), old,
            "its schema is 'roa-run/3', written without the checksums of roa-run/4",
            "write into a new -o file")
    D.flip_in(old, "scan/constant/traj/t_decided")   # unchecked: read as it is
    assert contained(["report", str(old)], seconds=60)["code"] == 0
