import pytest
import torch

from otter_exp.models.embedded import WordTokenizer, create_embedded
from otter_exp.pretrain.data import BatchSampler, Corpus
from otter_exp.pretrain.loss import multi_positive_loss
from otter_exp.pretrain.readout import preprocess
from otter_exp.pretrain.train import TrainSettings, lr_at, train


def _fixed_batch_loss(model, batch, tok):
    with torch.no_grad():
        img = model.encode_image(preprocess(batch["images"], model), normalize=True)
        txt = model.encode_text(tok(batch["captions"]), normalize=True)
        return multi_positive_loss(img, txt, model.logit_scale, batch["positive"]).item()


def test_a_few_steps_lower_the_loss(train_corpus, tmp_path):
    corpus, tok = Corpus(train_corpus), WordTokenizer.load()
    batch = BatchSampler(corpus, 24, seed=9).sample()  # the whole tiny corpus, fixed captions
    torch.manual_seed(0)
    before = _fixed_batch_loss(create_embedded("otter-emb-tiny", "none"), batch, tok)
    s = TrainSettings(
        model="otter-emb-tiny", steps=25, batch_size=24, lr=2e-3, warmup_steps=3, threads=1, log_every=5
    )
    model, summary = train(corpus, s, log_path=tmp_path / "log.csv", tokenizer=tok)
    after = _fixed_batch_loss(model, batch, tok)
    assert summary["steps_done"] == 25 and summary["stopped_by"] == "steps"
    assert after < 0.95 * before, (before, after)  # measured: 2.25 -> 2.06 with these seeds
    assert (tmp_path / "log.csv").read_text().count("\n") == 7  # header + steps 0, 5, 10, 15, 20, 24


def test_schedule_warms_up_then_decays():
    s = TrainSettings(steps=100, warmup_steps=10, lr=1.0, min_lr_ratio=0.1)
    assert lr_at(0, s) == 0.1 and lr_at(9, s) == 1.0
    timed = TrainSettings(steps=100, warmup_steps=10, lr=1.0, min_lr_ratio=0.1, max_minutes=10)
    assert abs(lr_at(20, timed, minutes=10.0) - 0.1) < 1e-9  # the clock ends the schedule first
    assert abs(lr_at(100, s) - 0.1) < 1e-9
    assert lr_at(50, s) < lr_at(20, s)


@pytest.mark.parametrize("shape_classes,position,twin,words,hues",
                         [("text", 0.0, 1.0, 0.0, 0), ("prototype", 1.0, 1.0, 0.0, 4),
                          ("linear", 0.0, 4.0, 2.0, 6)])
def test_dense_training_runs_and_logs_its_terms(train_corpus, tmp_path, shape_classes, position, twin, words,
                                                hues):
    s = TrainSettings(
        recolour_images=hues,
        twin_weight=twin,
        word_shape_weight=words,
        offset_weight=position,
        centre_weight=position,
        model="otter-emb-tiny",
        steps=3,
        batch_size=24,
        warmup_steps=1,
        threads=1,
        log_every=1,
        dense=True,
        shape_classes=shape_classes,
    )
    _, summary = train(Corpus(train_corpus), s, log_path=tmp_path / "log.csv")
    ema = summary["final_dense_ema"]
    assert set(ema) == {"ce", "mass", "tok", "shape", "offset", "centre", "word_shape", "recolour"}
    assert all(ema[k] > 0 for k in ("ce", "mass", "tok", "shape"))
    assert ema["recolour"] > 0 if hues else ema["recolour"] == 0  # the repainted copies' shape term
    assert ema["word_shape"] > 0 if words else ema["word_shape"] == 0  # computed only when weighted
    # the position terms are computed only when weighted (0 in the log otherwise)
    assert (ema["offset"] > 0 and ema["centre"] > 0) if position else ema["offset"] == ema["centre"] == 0
    header = (tmp_path / "log.csv").read_text().splitlines()[0]
    assert "dense_ce" in header and "dense_offset" in header and "mass_scale" in header


def test_object_shape_loss_reads_each_objects_pooled_patches():
    from otter_exp.pretrain.train import object_shape_loss

    torch.manual_seed(0)
    b, n, d, shapes = 4, 9, 8, 3
    cover = torch.zeros(b, n, shapes)
    cover[0, :2, 0] = 1.0  # image 0: a shape-0 object over two patches, a shape-2 one over one
    cover[0, 5, 2] = 1.0
    cover[1, 3, 1] = 0.4  # too little of image 1 (0.4 patch) to count
    patches = torch.randn(b, n, d)
    head = torch.nn.Linear(d, shapes)
    got = object_shape_loss(patches, cover, head)
    pooled = torch.stack([patches[0, :2].mean(0), patches[0, 5]])  # the two counted objects
    want = torch.nn.functional.cross_entropy(head(pooled), torch.tensor([0, 2]))
    assert torch.allclose(got, want)
    # features that hold the shape let the head drive the loss down; none at all gives an exact zero
    patches = torch.zeros(b, n, d)
    patches[0, :2, 0] = 1.0
    patches[0, 5, 2] = 1.0
    opt = torch.optim.SGD(head.parameters(), lr=1.0)
    for _ in range(200):
        loss = object_shape_loss(patches, cover, head)
        opt.zero_grad()
        loss.backward()
        opt.step()
    assert loss.item() < 0.05
    assert object_shape_loss(patches, torch.zeros_like(cover), head).item() == 0.0


def test_word_shape_loss_picks_the_words_shape_among_the_centroids_of_its_colour():
    from otter_exp.pretrain.train import word_shape_loss

    # 2 colours x 2 shapes: combos 0 (c0, s0), 1 (c0, s1), 2 (c1, s0), 3 (c1, s1)
    b, n, d = 2, 4, 4
    cover = torch.zeros(b, n, 4)
    cover[0, 0, 0] = cover[1, 1, 0] = 1.0  # (c0, s0) in both images
    cover[0, 2, 1] = 1.0  # (c0, s1)
    cover[1, 3, 2] = 1.0  # (c1, s0); (c1, s1) nowhere
    patches = torch.zeros(b, n, d)
    patches[0, 0, 0] = patches[1, 1, 0] = 1.0
    patches[0, 2, 1] = 1.0
    patches[1, 3, 2] = 1.0
    scale = torch.tensor(0.0)  # 1/tau = 1
    q = torch.eye(4)[[0, 1, 2, 0]].requires_grad_(True)
    # words naming (c0, s0), (c0, s1), (c1, s0) (its colour has one candidate only: dropped), and a
    # non-naming word
    tok = torch.tensor([0, 1, 2, -1])
    got = word_shape_loss(q, tok, patches, cover, scale, n_shapes=2)
    logits = torch.tensor([[1.0, 0.0], [0.0, 1.0]])  # the two (c0, .) centroids; (c1, s0) is not a candidate
    assert torch.allclose(got, torch.nn.functional.cross_entropy(logits, torch.tensor([0, 1])))
    got.backward()
    assert q.grad[:2].abs().sum() > 0 and q.grad[2:].abs().sum() == 0
    # the image side gets no gradient from this term (centroids detached)
    p = patches.clone().requires_grad_(True)
    word_shape_loss(q.detach().requires_grad_(True), tok, p, cover, scale, n_shapes=2).backward()
    assert p.grad is None or p.grad.abs().sum() == 0
    # no colour with two shapes in the batch, or no naming word: an exact zero
    one = cover.clone()
    one[..., 1] = 0
    assert word_shape_loss(q, tok, patches, one, scale, n_shapes=2).item() == 0.0
    assert word_shape_loss(q, torch.full((4,), -1), patches, cover, scale, n_shapes=2).item() == 0.0
    assert word_shape_loss(q, None, patches, cover, scale).item() == 0.0


def test_unknown_dense_settings_are_refused(train_corpus):
    with pytest.raises(ValueError, match="shape_classes"):
        train(
            Corpus(train_corpus),
            TrainSettings(model="otter-emb-tiny", steps=1, dense=True, shape_classes="x"),
        )
    with pytest.raises(ValueError, match="readout"):
        train(Corpus(train_corpus), TrainSettings(model="otter-emb-tiny", steps=1, dense=True, readout="cls"))
    with pytest.raises(ValueError, match="word_shape_weight.*dense=true"):
        bad = TrainSettings(model="otter-emb-tiny", steps=1, dense=False, word_shape_weight=1)
        train(Corpus(train_corpus), bad)
    with pytest.raises(ValueError, match="recolour_images.*dense=true"):
        train(Corpus(train_corpus), TrainSettings(model="otter-emb-tiny", steps=1, recolour_images=4))
    with pytest.raises(ValueError, match="recolour_weight"):
        bad = TrainSettings(model="otter-emb-tiny", steps=1, dense=True, recolour_images=4,
                            recolour_weight=-1.0)
        train(Corpus(train_corpus), bad)
    with pytest.raises(ValueError, match="twin_weight"):
        train(Corpus(train_corpus), TrainSettings(model="otter-emb-tiny", steps=1, dense=True, twin_weight=0))


def test_init_fine_tunes_from_given_weights(train_corpus, tmp_path):
    """train.init=<path> starts from those weights (a fine-tune), not from a random init."""
    from otter_exp.pretrain.weights import save_fp16

    corpus = Corpus(train_corpus)
    marked = create_embedded("otter-emb-tiny", "none")
    with torch.no_grad():  # weights no random init gives: a logit scale of 50, a doubled projection
        marked.logit_scale.fill_(torch.log(torch.tensor(50.0)))
        marked.visual.proj.mul_(2.0)
    path = save_fp16(marked, tmp_path / "tiny.safetensors")
    s = TrainSettings(model="otter-emb-tiny", steps=1, batch_size=24, lr=1e-9, warmup_steps=1, threads=1)
    tuned, summary = train(corpus, TrainSettings(**{**s.__dict__, "init": str(path)}))
    scratch, _ = train(corpus, s)
    assert summary["steps_done"] == 1
    assert abs(tuned.logit_scale.exp().item() - 50.0) < 0.1  # one step at lr 1e-9: the file's weights
    assert torch.allclose(tuned.visual.proj, marked.visual.proj.half().float(), atol=1e-4)
    assert abs(scratch.logit_scale.exp().item() - 50.0) > 10
    with pytest.raises(FileNotFoundError, match="not found"):
        train(corpus, TrainSettings(**{**s.__dict__, "init": str(tmp_path / "missing.safetensors")}))
