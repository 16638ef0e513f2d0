"""The corpus vocabulary: every word a caption or a robot instruction can use, in a fixed order.

The vocabulary is shipped as ``otter_exp/assets/vocab.json`` next to the weights; this module
rebuilds it from the catalog (``python -m otter_exp.pretrain.vocab`` rewrites the file).
"""

from __future__ import annotations

from otter_exp.envs import catalog
from otter_exp.models.embedded import VOCAB, WordTokenizer

CONTEXT_LENGTH = 16  # >= 15: the policy reads the first K=15 per-token features

# Words of captions and of robot instructions beyond the catalog's own names.
FUNCTION_WORDS = (
    "a an the of and or with to in into on onto from at by for is are this that it its there"
    " photo picture image view close up top side left right front behind near next far above below"
    " between object objects thing something table tabletop scene some two three four five one"
    " pick grasp grab take lift put place move push pull open close drop set stack get"
    " bring hand inside out over under toward towards away handle gripper robot arm"
    " shaped colored coloured big tiny little color shape size first second other"
).split()


def plural(word: str) -> str:
    return word + ("es" if word.endswith(("sh", "ch", "x")) else "s")


def build_vocab() -> list[str]:
    """Specials first, EOT last (the largest id), catalog names, function words, plurals."""
    words: list[str] = []
    for table in (
        catalog.COLORS,
        catalog.CONTAINER_COLORS,
        catalog.SHAPES,
        catalog.SIZES,
        catalog.CONTAINERS,
    ):
        words.extend(table)
    words.extend(catalog.FIXTURES)
    words.extend(FUNCTION_WORDS)
    words.extend(plural(w) for w in (*catalog.SHAPES, *catalog.CONTAINERS, *catalog.FIXTURES))
    seen: set[str] = set()
    ordered = [w for w in words if not (w in seen or seen.add(w))]
    return ["<pad>", "<sot>", "<unk>", *ordered, "<eot>"]


def build_tokenizer() -> WordTokenizer:
    return WordTokenizer(build_vocab(), CONTEXT_LENGTH)


if __name__ == "__main__":
    build_tokenizer().save(VOCAB)
    print(f"wrote {VOCAB}")
