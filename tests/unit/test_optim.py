"""Optimizers and schedules are injected by Hydra (``model.optimizer``, ``model.scheduler``):
each LightningModule option builds the ones its config names, with the config's numbers."""

from __future__ import annotations

import pytest
import torch
from factories import compose_cfg, module_kwargs
from hydra.utils import instantiate

from surgact.models.optim import NoamSchedule, configure, noam_lambda

SEQUENCE_MODELS = ["recognition_offline", "context_offline"]


@pytest.mark.parametrize(
    ("option", "optimizer", "scheduler"),
    [
        ("recognition", torch.optim.Adam, NoamSchedule),
        ("context", torch.optim.Adam, NoamSchedule),
        ("prediction", torch.optim.Adam, NoamSchedule),
        *(
            (m, torch.optim.AdamW, torch.optim.lr_scheduler.CosineAnnealingLR)
            for m in SEQUENCE_MODELS
        ),
        ("errors", torch.optim.AdamW, None),
        ("errors_online", torch.optim.AdamW, None),
    ],
)
def test_each_option_injects_its_optimizer_and_schedule(option, optimizer, scheduler) -> None:
    model = compose_cfg(f"model={option}", "trainer.max_epochs=7").model
    built = instantiate(model.optimizer)([torch.nn.Parameter(torch.zeros(2))])
    assert type(built) is optimizer
    assert built.defaults["lr"] == model.optimizer.lr
    assert built.defaults["weight_decay"] == model.optimizer.weight_decay
    if scheduler is None:
        assert model.scheduler is None
        return
    schedule = instantiate(model.scheduler)(built)
    assert type(schedule) is scheduler
    if scheduler is NoamSchedule:
        assert model.scheduler.d_model == model.net.d_model  # follows the network's width
    else:
        assert schedule.T_max == 7  # the epochs of the run


def test_the_noam_schedule_steps_every_batch_at_the_noam_rate() -> None:
    param = torch.nn.Parameter(torch.zeros(2))
    optimizer = {"_target_": "torch.optim.Adam", "lr": 1.0}
    scheduler = {"_target_": "surgact.models.optim.NoamSchedule", "d_model": 16}
    scheduler |= {"warmup_steps": 4, "lr_factor": 2.0}
    out = configure([param], optimizer, scheduler)
    assert out["lr_scheduler"]["interval"] == "step"
    rate = noam_lambda(16, 4, 2.0)
    for step in range(1, 6):
        out["optimizer"].step()
        out["lr_scheduler"]["scheduler"].step()
        assert out["optimizer"].param_groups[0]["lr"] == pytest.approx(rate(step))


def test_a_module_keeps_plain_settings_and_builds_them_again() -> None:
    """The checkpoint keeps the optimizer's and schedule's class and settings (plain values),
    from which configure_optimizers builds them."""
    from surgact.models.recognition_offline import OfflineRecognitionModule

    kwargs = module_kwargs("recognition_offline", {"channels": 8, "n_layers": 2})
    module = OfflineRecognitionModule(in_dim=4, n_classes=3, **kwargs)
    saved = module.hparams["optimizer"]
    assert saved["_target_"].endswith(".AdamW") and saved["lr"] == 0.004
    assert module.hparams["scheduler"]["_target_"].endswith("CosineAnnealingLR")
    again = OfflineRecognitionModule(
        in_dim=4, n_classes=3, **{**kwargs, "optimizer": saved, "scheduler": None}
    )
    built = configure(again.parameters(), again.hparams.optimizer, again.hparams.scheduler)
    assert type(built) is torch.optim.AdamW and built.defaults["lr"] == 0.004
