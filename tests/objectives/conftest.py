import pytest
import torch


@pytest.fixture
def one_thread():
    """The short training runs on one intra-op thread (tiny tensors: more threads only contend), restored after."""
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(threads)
