"""The agents of the closed-loop trainer, one module each with the config dataclass it owns.

* :mod:`training.agents.base`: the :class:`~training.agents.base.Agent` protocol the loop talks to, what the loop
  tells every agent (:class:`~training.agents.base.LoopSettings`), and the small parts agents share (``mlp``,
  epsilon-greedy, categorical sampling).
* :mod:`training.agents.dqn`: the paper's DQN on latent states (``DQNAgentConfig``).
* :mod:`training.agents.pixel_dqn`: the same DQN with a CNN encoder on BEV pixels (``PixelDQNAgentConfig``).
* :mod:`training.agents.sac`: discrete soft actor-critic on pixels, the core of the two below (``SACConfig``).
* :mod:`training.agents.sac_ae`: SAC-AE (``SACAEAgentConfig``); :mod:`training.agents.curl`: CURL
  (``CURLAgentConfig``).

Which method uses which agent is the registry's business (:mod:`training.methods`); no agent module knows a
method name or reads the loop's config.
"""
