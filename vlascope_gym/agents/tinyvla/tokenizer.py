"""A deterministic, Llama-2-shaped tokenizer built in code (nothing is downloaded).

Llama-2's tokenizer is a 32000-piece SentencePiece model: ``<unk>`` 0, ``<s>`` 1, ``</s>`` 2,
256 byte-fallback pieces ``<0x00>``..``<0xFF>`` at 3..258, whole-word pieces with the
``"▁"`` word-start marker, ``"▁"`` alone at 29871 and single characters after it; OpenVLA adds
``<PAD>`` at 32000 and overwrites the 256 least used ids (31744..31999) with its action bins.

This tokenizer keeps that layout so OpenVLA's id arithmetic holds unchanged: the same special
ids, byte fallback (so ``"\\n"`` becomes ``<0x0A>`` as in Llama-2), ``"▁"`` at
:data:`~vlascope_gym.agents.action_tokens.EMPTY_TOKEN_ID`, ``<PAD>`` at 32000, and action
pieces ``<action_i>`` (bin ``i`` at id ``31999 - i``) at the top. Its word list is small: the
OpenVLA prompt and the LIBERO-Spatial instructions' words, plus common manipulation words; other
words split into letter pairs and letters, as a subword tokenizer splits rare words. The
remaining ids are inert filler pieces that ordinary text never produces. It is a Unigram model
(SentencePiece's algorithm) in Hugging Face ``tokenizers``, wrapped as a
``PreTrainedTokenizerFast`` that ``AutoTokenizer`` saves and loads.
"""

from __future__ import annotations

import string

from vlascope_gym.agents.action_tokens import EMPTY_TOKEN_ID, LLAMA_VOCAB_SIZE, N_ACTION_BINS

PAD_TOKEN = "<PAD>"
SPECIAL_TOKENS = ("<unk>", "<s>", "</s>")

# Whole-word pieces: OpenVLA's prompt, LIBERO-Spatial's instructions, and nearby vocabulary
# (so paraphrased instructions still tokenize into words, as with Llama-2).
WORDS = (
    "In What Out Pick Place Put "
    "in what action should the robot take to out "
    "pick up black bowl between plate and ramekin place it on next from table center "
    "cookie box top drawer of wooden cabinet stove "
    "a an at by into onto under over near left right front back behind beside middle side "
    "put move grab lift set drop push pull open close turn get bring "
    "red white blue green yellow brown small large big dish cup mug tray sink shelf counter "
    "that this which one two first second other is are be then with for"
).split()

_WORD_SCORE = -5.0  # a known word beats any split into pieces
_PAIR_SCORE = -12.0
_CHAR_SCORE = -10.0  # two letters as a pair (-12) beat two single letters (-20)
_UNUSED_SCORE = -100.0


def _vocabulary() -> list[tuple[str, float]]:
    pieces: list[tuple[str, float]] = [(tok, 0.0) for tok in SPECIAL_TOKENS]
    pieces += [(f"<0x{b:02X}>", 0.0) for b in range(256)]
    seen = {p for p, _ in pieces}

    def add(piece: str, score: float) -> None:
        if piece not in seen:
            seen.add(piece)
            pieces.append((piece, score))

    for word in WORDS:
        add("▁" + word, _WORD_SCORE)
    add("Out", _WORD_SCORE)  # the prompt's "\nOut:" has no word-start marker before "Out"
    letters = string.ascii_lowercase
    for a in letters:
        for b in letters:
            add(a + b, _PAIR_SCORE)
            add("▁" + a + b, _PAIR_SCORE)
    # Everything up to "▁" is regular pieces or filler; then single characters, as in Llama-2.
    n_filler = EMPTY_TOKEN_ID - len(pieces)
    pieces += [(f"<unused_{i}>", _UNUSED_SCORE) for i in range(n_filler)]
    pieces.append(("▁", _CHAR_SCORE))
    for char in string.printable:
        if char not in string.whitespace:
            add(char, _CHAR_SCORE)
            add("▁" + char, _CHAR_SCORE)
    n_more = LLAMA_VOCAB_SIZE - N_ACTION_BINS - len(pieces)
    pieces += [(f"<unused_{n_filler + i}>", _UNUSED_SCORE) for i in range(n_more)]
    # Bin i is id 31999 - i, so the pieces count down from the top of the vocabulary.
    pieces += [(f"<action_{N_ACTION_BINS - 1 - i}>", _UNUSED_SCORE) for i in range(N_ACTION_BINS)]
    assert len(pieces) == LLAMA_VOCAB_SIZE and pieces[EMPTY_TOKEN_ID][0] == "▁"
    return pieces


def build_tokenizer():
    """A ``PreTrainedTokenizerFast`` with Llama-2's layout; the same object on every call."""
    from tokenizers import AddedToken, Tokenizer, decoders, models, normalizers, processors
    from transformers import PreTrainedTokenizerFast

    backend = Tokenizer(models.Unigram(_vocabulary(), unk_id=0, byte_fallback=True))
    backend.normalizer = normalizers.Sequence(
        [normalizers.Prepend("▁"), normalizers.Replace(" ", "▁")]
    )
    backend.decoder = decoders.Sequence(
        [
            decoders.Replace("▁", " "),
            decoders.ByteFallback(),
            decoders.Fuse(),
            decoders.Strip(content=" ", left=1, right=0),
        ]
    )
    backend.post_processor = processors.TemplateProcessing(
        single="<s> $A", pair="<s> $A <s> $B", special_tokens=[("<s>", 1)]
    )
    backend.add_special_tokens([AddedToken(tok, normalized=False) for tok in SPECIAL_TOKENS])
    tokenizer = PreTrainedTokenizerFast(
        tokenizer_object=backend,
        bos_token="<s>",
        eos_token="</s>",
        unk_token="<unk>",
        padding_side="right",
        model_input_names=["input_ids", "attention_mask"],
        model_max_length=2048,
    )
    tokenizer.add_special_tokens({"pad_token": PAD_TOKEN})
    return tokenizer
