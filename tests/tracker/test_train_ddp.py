"""Scale-out: two gloo processes on the CPU train a few steps and end with identical weights."""
from __future__ import annotations

import os
import socket
from pathlib import Path

import pytest
import torch
import torch.multiprocessing as mp

from tests.tracker.test_train_loop import make_moving_box_sequences, tiny_config


def _free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def _worker(rank: int, world: int, port: int, tmp: str) -> None:
    os.environ.update(MASTER_ADDR="127.0.0.1", MASTER_PORT=str(port), RANK=str(rank), WORLD_SIZE=str(world),
                      LOCAL_RANK=str(rank))
    import torch.distributed as dist

    from tracker.train.trainer import Trainer

    cfg = tiny_config(Path(tmp), Path(tmp) / "data", max_steps=3, epochs=2)
    trainer = Trainer(cfg, show_progress=False)
    trainer.fit()
    torch.save({k: v.detach().clone() for k, v in trainer.model.state_dict().items()},
               Path(tmp) / f"weights_rank{rank}.pt")
    with open(Path(tmp) / f"steps_rank{rank}.txt", "w") as fh:
        fh.write(f"{trainer.state.global_step} {trainer.state.pairs_seen} {trainer.batches_per_epoch}")
    dist.destroy_process_group()


@pytest.mark.slow
def test_two_gloo_processes_end_with_identical_weights(tmp_path):
    make_moving_box_sequences(tmp_path / "data")
    mp.spawn(_worker, args=(2, _free_port(), str(tmp_path)), nprocs=2, join=True)
    a = torch.load(tmp_path / "weights_rank0.pt")
    b = torch.load(tmp_path / "weights_rank1.pt")
    assert a.keys() == b.keys()
    for k in a:
        assert torch.equal(a[k], b[k]), k
    # both ranks took 3 steps over 2 x 2 pairs each; 8 pairs per epoch over 2 ranks x batch 2 -> 2 batches
    for rank in (0, 1):
        assert (tmp_path / f"steps_rank{rank}.txt").read_text() == "3 12 2"
    # only rank 0 writes logs and checkpoints
    assert (tmp_path / "run" / "metrics.csv").is_file()
    assert len((tmp_path / "run" / "metrics.csv").read_text().strip().splitlines()) == 1 + 3
