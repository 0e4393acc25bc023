"""rl-zoo3's hook for third-party code: it imports a module named ``custom_envs`` (if one is on the path) before it
parses ``--algo``. This one registers GRPO (:func:`sb3_rtw.zoo.register`) and rtw_drive's envs, so that rl-zoo3's own
commands know ``--algo grpo``::

    PYTHONPATH=examples/zoo_plugin python -m rl_zoo3.enjoy --algo grpo --env CartPole-v1 -f logs --no-render
    PYTHONPATH=examples/zoo_plugin python -m rl_zoo3.train --algo grpo --env CartPole-v1 -conf examples/hyperparams/grpo.yml
"""

import rtw_drive  # noqa: F401  (registers the rtw_drive/* gymnasium ids)

from sb3_rtw.zoo import register

register()
