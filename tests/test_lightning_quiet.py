"""The README's Lightning run prints neither Lightning's litlogger advert, nor "configure_optimizers returned
None", nor Lightning's LeafSpec deprecation warning."""

import logging
import warnings

import torch

from cimodel import RBCIL
from cimodel.experiments.lightning import ConceptLearningModule, ConceptStreamDataModule, fold_trainer


def test_fold_trainer_run_is_quiet(tmp_path, capsys, caplog):
    g = torch.Generator().manual_seed(0)
    t = torch.linspace(0, 1, 30, dtype=torch.float64)
    shapes = [torch.stack([t, t], 1), torch.stack([t, -t], 1)]
    feats = [s + 0.02 * torch.randn(s.shape, generator=g, dtype=s.dtype) for s in shapes for _ in range(8)]
    labels = ["up"] * 8 + ["down"] * 8
    dm = ConceptStreamDataModule(feats, labels, k=4, fold=0)
    module = ConceptLearningModule(RBCIL(n_features=2, n_states=3))
    with warnings.catch_warnings(record=True) as caught, caplog.at_level(logging.INFO):
        warnings.simplefilter("always")
        trainer = fold_trainer(tmp_path, enable_progress_bar=False)
        trainer.fit(module, datamodule=dm)
        trainer.test(module, datamodule=dm, verbose=False)
    said = capsys.readouterr()
    text = said.out + said.err + caplog.text + "\n".join(str(w.message) for w in caught)
    for noise in ("litlogger", "configure_optimizers", "LeafSpec"):
        assert noise not in text, f"{noise!r} in the output:\n{text}"
    assert float(trainer.callback_metrics["test/accuracy"]) == 1.0
