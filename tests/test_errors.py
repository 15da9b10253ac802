"""`verigan._errors.read_text` / `read_bytes`: one InputError naming the file and what is wrong with it."""

import pytest

from verigan._errors import InputError, read_bytes, read_text


def test_reading_a_file_names_it_and_the_problem(tmp_path):
    (tmp_path / "ok.txt").write_text("x = 1\n")
    assert read_text(tmp_path / "ok.txt") == "x = 1\n" and read_bytes(tmp_path / "ok.txt") == b"x = 1\n"
    for read in (read_text, read_bytes):
        with pytest.raises(InputError, match=r"absent.txt: no such file$"):
            read(tmp_path / "absent.txt")
        with pytest.raises(InputError, match=rf"{tmp_path.name}: cannot read \(Is a directory\)$"):
            read(tmp_path)
    (tmp_path / "bin.nnet").write_bytes(b"\xff\xfe\x00")
    with pytest.raises(InputError, match=r"bin.nnet: cannot read as NNet text \('utf-8' codec"):
        read_text(tmp_path / "bin.nnet", "NNet text")
