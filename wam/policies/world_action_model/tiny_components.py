"""A tiny random diffusers Wan folder on disk: ``transformer/``, ``vae/``, ``text_encoder/``, ``tokenizer/``.

No pretrained Wan, VAE or T5 files can be downloaded here, so tests (and anyone checking the loading
code offline) build this folder and load it through exactly the code that loads the real
Wan2.2-TI2V-5B folder. The tokenizer is trained locally with the ``tokenizers`` library (a Unigram
model, saved as ``tokenizer.json``): in transformers 5, ``T5Tokenizer(vocab_file=...)`` without a real
SentencePiece file silently maps every word to ``<unk>``.
"""

from __future__ import annotations

from pathlib import Path

import torch

from wam.policies.world_action_model.batch import EXAMPLE_TASKS

CORPUS = (
    *EXAMPLE_TASKS,
    "open the top drawer and put the bowl inside",
    "put the cream cheese in the bowl",
    "turn on the stove",
    "put the wine bottle on top of the cabinet",
    "push the plate to the front of the stove",
    "pick up the ketchup and place it in the basket",
    "close the microwave",
    "put both moka pots on the stove",
)


def train_tokenizer(folder: str | Path, corpus: tuple[str, ...] = CORPUS, vocab_size: int = 200) -> Path:
    """Train a Unigram tokenizer on ``corpus``; save it (``tokenizer.json``) as a T5-style fast tokenizer."""
    from tokenizers import Tokenizer, decoders, models, normalizers, pre_tokenizers, processors, trainers
    from transformers import PreTrainedTokenizerFast

    tok = Tokenizer(models.Unigram())
    tok.normalizer = normalizers.NFKC()
    tok.pre_tokenizer = pre_tokenizers.Metaspace()
    tok.decoder = decoders.Metaspace()
    trainer = trainers.UnigramTrainer(
        vocab_size=vocab_size, special_tokens=["<pad>", "</s>", "<unk>"], unk_token="<unk>"
    )
    tok.train_from_iterator(list(corpus) * 4, trainer)
    tok.post_processor = processors.TemplateProcessing(
        single="$A </s>", special_tokens=[("</s>", tok.token_to_id("</s>"))]
    )
    fast = PreTrainedTokenizerFast(
        tokenizer_object=tok, pad_token="<pad>", eos_token="</s>", unk_token="<unk>"
    )
    folder = Path(folder)
    fast.save_pretrained(folder)
    return folder


def save_tiny_wan_folder(
    root: str | Path,
    latent_channels: int = 16,
    text_dim: int = 32,
    seed: int = 0,
    vae_channels: int | None = None,
) -> Path:
    """Write a tiny random Wan2.2-style folder under ``root`` and return it.

    ``vae_channels`` (default ``latent_channels``) sets the VAE's z_dim: pass another value to build a
    folder whose VAE and transformer disagree (to test the error).
    """
    from diffusers import AutoencoderKLWan, WanTransformer3DModel
    from transformers import UMT5Config, UMT5EncoderModel

    root = Path(root)
    torch.manual_seed(seed)
    WanTransformer3DModel(
        patch_size=(1, 2, 2),
        num_attention_heads=2,
        attention_head_dim=24,
        in_channels=latent_channels,
        out_channels=latent_channels,
        text_dim=text_dim,
        freq_dim=32,
        ffn_dim=64,
        num_layers=2,
        cross_attn_norm=True,
        qk_norm="rms_norm_across_heads",
        eps=1e-6,
    ).save_pretrained(root / "transformer")
    z = vae_channels or latent_channels
    AutoencoderKLWan(
        base_dim=8,
        decoder_base_dim=8,
        z_dim=z,
        dim_mult=[1, 1, 1, 1],
        num_res_blocks=1,
        temperal_downsample=[False, True, True],
        is_residual=True,
        in_channels=12,
        out_channels=12,
        patch_size=2,
        scale_factor_spatial=16,
        scale_factor_temporal=4,
        latents_mean=[0.1 * (i % 5) for i in range(z)],
        latents_std=[1.0 + 0.1 * (i % 3) for i in range(z)],
    ).save_pretrained(root / "vae")
    tokenizer_dir = train_tokenizer(root / "tokenizer")
    from transformers import AutoTokenizer

    vocab = len(AutoTokenizer.from_pretrained(tokenizer_dir))
    UMT5EncoderModel(
        UMT5Config(
            vocab_size=vocab,
            d_model=text_dim,
            d_kv=8,
            d_ff=64,
            num_layers=2,
            num_heads=4,
            relative_attention_num_buckets=8,
            pad_token_id=0,
            eos_token_id=1,
        )
    ).save_pretrained(root / "text_encoder")
    return root
