"""The generator slot: VLM backends (OpenAI-compatible, Anthropic), replay, and the offline proposer.

Start at :func:`make_proposer`; see docs/vlm.md. Nothing heavy is imported here.
"""

from .budget import RunBudget
from .registry import make_proposer, register, registered

__all__ = ["RunBudget", "make_proposer", "register", "registered"]
