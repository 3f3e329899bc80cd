"""Text encoders: the offline MiniLM default, command validation, caching, the optional CLIP extra."""
import importlib.util

import pytest
import torch

from rvt_ros.policy.text import ClipRN50Encoder, MiniLMEncoder, TextEncoderError, make_text_encoder, minilm_model_dir, validate_command


@pytest.fixture(scope="module")
def minilm():
    return MiniLMEncoder()


def test_model_files_come_from_the_package():
    d = minilm_model_dir()
    assert (d / "model.safetensors").is_file() and (d / "tokenizer.json").is_file()


def test_minilm_tokens_and_mask(minilm):
    e = minilm.encode("  open the top drawer ")
    assert e.tokens.shape == (77, 384) and e.tokens.dtype == torch.float32
    assert e.mask.shape == (77,) and e.mask.dtype == torch.bool
    n = int(e.mask.sum())
    assert n == len(minilm.tokenizer("open the top drawer")["input_ids"])  # [CLS] ... [SEP]
    assert bool(e.mask[:n].all()) and not bool(e.mask[n:].any())
    assert torch.all(e.tokens[n:] == 0) and e.tokens[:n].abs().sum() > 0
    other = minilm.encode("push the red button")
    assert not torch.allclose(e.tokens, other.tokens)
    tokens, mask = minilm.encode_batch(["open the top drawer", "push the red button"])
    assert tokens.shape == (2, 77, 384) and mask.shape == (2, 77)
    torch.testing.assert_close(tokens[0], e.tokens)


def test_new_commands_are_encoded_together_as_each_would_be_alone(minilm):
    texts = ["open the drawer", "could you please push the red button, then the lime one", "go"]
    alone = [minilm.encode(t) for t in texts]
    fresh = MiniLMEncoder(cache_size=8)
    together = fresh.encode_many(texts + [texts[0]])
    assert fresh.cache_misses == 3 and fresh.cache_hits == 1
    for a, b in zip(alone + alone[:1], together):
        assert torch.equal(a.mask, b.mask)
        torch.testing.assert_close(a.tokens, b.tokens, atol=1e-5, rtol=1e-4)
    s = fresh.sentence_embeddings(texts)
    assert s.shape == (3, 384) and torch.allclose(s.norm(dim=1), torch.ones(3))


def test_repeated_commands_are_cached(minilm):
    minilm.encode("stack the blocks")
    hits, misses = minilm.cache_hits, minilm.cache_misses
    a = minilm.encode("stack the blocks")
    b = minilm.encode("  stack the blocks")  # same command after stripping
    assert minilm.cache_hits == hits + 2 and minilm.cache_misses == misses
    a.tokens.zero_()  # callers get copies: the cache cannot be corrupted
    assert torch.equal(b.tokens, minilm.encode("stack the blocks").tokens) and b.tokens.abs().sum() > 0


@pytest.mark.parametrize("bad", ["", "   ", "x" * 300, "open\nthe drawer", "push\x00", "tab\there", 42, None])
def test_bad_commands_are_rejected(minilm, bad):
    with pytest.raises(TextEncoderError):
        minilm.encode(bad)


def test_too_many_tokens_is_rejected(minilm):
    command = " ".join(["xq"] * 80)  # < 256 characters, > 77 word pieces
    assert len(command) <= 256
    with pytest.raises(TextEncoderError, match="tokens"):
        minilm.encode(command)


def test_validate_command():
    assert validate_command("  push the button ") == "push the button"
    assert validate_command("put the cup in the café") == "put the cup in the café"


def test_clip_missing_weights_is_a_clear_error(tmp_path):
    with pytest.raises(TextEncoderError, match="weights file"):
        ClipRN50Encoder(tmp_path / "RN50.pt")
    with pytest.raises(TextEncoderError, match="weights file"):
        make_text_encoder({"name": "clip-rn50"})


@pytest.mark.skipif(importlib.util.find_spec("open_clip") is not None, reason="open_clip is installed")
def test_clip_without_open_clip_is_a_clear_error(tmp_path):
    weights = tmp_path / "RN50.pt"
    weights.write_bytes(b"not really weights")
    with pytest.raises(TextEncoderError, match="open_clip"):
        ClipRN50Encoder(weights)


def test_make_text_encoder(minilm):
    with pytest.raises(TextEncoderError, match="unknown"):
        make_text_encoder("bert-large")
    enc = make_text_encoder(minilm.to_config())
    assert enc.to_config() == {"name": "minilm", "token_dim": 384, "max_tokens": 77, "layers": [6]}
    # a checkpoint written before `layers` existed builds the same encoder
    old = make_text_encoder({"name": "minilm", "token_dim": 384, "max_tokens": 77})
    torch.testing.assert_close(old.encode("open the left drawer").tokens, minilm.encode("open the left drawer").tokens)
    with pytest.raises(TextEncoderError, match="384"):
        make_text_encoder({"name": "minilm", "token_dim": 512})


def test_minilm_layers_concatenate_hidden_states(minilm):
    mixed = make_text_encoder({"name": "minilm", "layers": [0, 6]})
    assert mixed.token_dim == 768 and mixed.to_config()["layers"] == [0, 6]
    e, last = mixed.encode("open the left drawer"), minilm.encode("open the left drawer")
    assert e.tokens.shape == (77, 768) and torch.equal(e.mask, last.mask)
    torch.testing.assert_close(e.tokens[:, 384:], last.tokens)  # layer 6 is the default's tokens
    # layer 0 holds "left" and "right" further apart than the last layer (the reason for the option)
    right = mixed.encode("open the right drawer")
    cos = torch.nn.functional.cosine_similarity
    word = 3  # [CLS] open the left drawer [SEP]
    assert cos(e.tokens[word, :384], right.tokens[word, :384], dim=0) < cos(e.tokens[word, 384:], right.tokens[word, 384:], dim=0) - 0.2
    for bad in ([], [7], [6, 6], [-1]):
        with pytest.raises(TextEncoderError, match="layers"):
            make_text_encoder({"name": "minilm", "layers": bad})
    with pytest.raises(TextEncoderError, match="768"):
        make_text_encoder({"name": "minilm", "layers": [0, 6], "token_dim": 384})


def test_sentence_token_is_the_pooled_embedding_in_the_last_position(minilm):
    enc = make_text_encoder({"name": "minilm", "sentence_token": True})
    assert enc.to_config() == {**minilm.to_config(), "sentence_token": True}
    assert "sentence_token" not in minilm.to_config()  # configs from before the option stay equal
    e, words = enc.encode("open the left drawer"), minilm.encode("open the left drawer")
    n = int(words.mask.sum())
    assert torch.equal(e.mask[:-1], words.mask[:-1]) and bool(e.mask[-1]) and int(e.mask.sum()) == n + 1
    torch.testing.assert_close(e.tokens[:-1], words.tokens[:-1])  # the word tokens are unchanged
    torch.testing.assert_close(e.tokens[-1], minilm.sentence_embeddings(["open the left drawer"])[0], atol=1e-5, rtol=1e-4)
    assert not torch.allclose(e.tokens[-1], enc.encode("push the red button").tokens[-1])
    # the words get one position fewer; a sentence embedding of several layers' width does not exist
    longest = " ".join(["xq"] * 37) + " a"  # [CLS] + 75 word pieces + [SEP] = 77
    assert int(minilm.encode(longest).mask.sum()) == 77
    with pytest.raises(TextEncoderError, match="at most 76"):
        enc.encode(longest)
    with pytest.raises(TextEncoderError, match="one layer"):
        make_text_encoder({"name": "minilm", "layers": [0, 6], "sentence_token": True})
