"""
The research shelf: the options that lost in this project's measurements, and the controls, kept runnable under their
names so that every record, yml file and reproduction command that names them still works.

Importing this package registers them into the core registries (``model_trainer=``, ``expansion_trust=``, the causal
trainer's ``discovery=``, the invariant trainer's ``critic_update=``); a research name given to any of them imports it
on first use (:mod:`sb3_invariant_mbrl.registry`), so nobody has to. What each option did, and why it is here: the
``research/`` folder of the repository.
"""

from sb3_invariant_mbrl.research import critics, discovery, expansion_trust, trainers

__all__ = ["critics", "discovery", "expansion_trust", "trainers"]
