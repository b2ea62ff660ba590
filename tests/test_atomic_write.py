import json
import os

import pytest
import torch

from torchrl_multicalf.atomic_write import atomic_write


class TestAtomicWrite:
    def test_text_bytes_and_callable(self, tmp_path):
        assert atomic_write(tmp_path / "a" / "x.json", '{"a": 1}').read_text() == '{"a": 1}'
        assert atomic_write(tmp_path / "y.bin", b"\x00\x01").read_bytes() == b"\x00\x01"
        path = atomic_write(tmp_path / "z.pt", lambda f: torch.save({"w": torch.ones(2)}, f))
        assert torch.equal(torch.load(path)["w"], torch.ones(2))
        assert sorted(os.listdir(tmp_path)) == ["a", "y.bin", "z.pt"]

    @pytest.mark.parametrize("error", [RuntimeError("disk full"), KeyboardInterrupt()])
    def test_a_failed_write_keeps_the_old_file(self, tmp_path, error):
        path = atomic_write(tmp_path / "cell.json", json.dumps({"returns": [1.0, 2.0]}))

        def half_then_fail(f):
            f.write(b'{"returns": [1.0')
            raise error

        with pytest.raises(type(error)):
            atomic_write(path, half_then_fail)
        assert json.loads(path.read_text()) == {"returns": [1.0, 2.0]}  # the old content, whole
        assert os.listdir(tmp_path) == ["cell.json"]  # no temporary file left

    def test_bad_data(self, tmp_path):
        with pytest.raises(TypeError, match="data must be str, bytes or a callable writing to a binary file; got int"):
            atomic_write(tmp_path / "x", 3)  # type: ignore[arg-type]
