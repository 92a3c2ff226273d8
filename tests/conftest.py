import pytest
import torch


@pytest.fixture(autouse=True)
def _single_thread():
    # CI has two cores shared by the suite; one thread keeps timings predictable.
    torch.set_num_threads(1)
