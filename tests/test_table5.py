"""The paper's per-task network sizes against what the code resolves and builds (issue 24: "Table 5's
per-task encoder sizes and embedding dimensions ... checked against the paper before the runs").

Paper values, from the LaTeX source (shared/paper/000_308a73c834eaa113.txt):
* Table 5 (``tab:ib_parameter``, "BCPO Parameters"): batch size 128; IB embedding dim 2 / 4 / 4 / 4 / 15 /
  30; IB encoder hidden units [256, 256, 64] for Cartpole, [512, 512, 128] otherwise; GeLU; layer norm;
  beta 1.0e-04 -> 0.1; number of contexts 8 / 4; negatives (InfoNCE) 7 / 3; "MSE and encoders of PEARL and
  BCPO are sharing the same backbone".
* Table 3 (``tab:env_setup``): state / action dims and the policy hidden layers, [256, 256] except
  [256, 256, 256] for Ant and Humanoid.
"""

from __future__ import annotations

import pytest
import torch
from torch import nn

from bcpo_cli.algos import ALGOS
from bcpo_cli.encoders import encoder_shape
from bcpo_cli.envs import TASKS, make_env
from bcpo_cli.experiment import make_run_config

TASK_ORDER = ("cartpole", "hopper", "walker2d", "halfcheetah", "ant", "humanoid")
EMBEDDING = dict(zip(TASK_ORDER, (2, 4, 4, 4, 15, 30), strict=True))  # Table 5 "IB embedding dim"
ENCODER_HIDDEN = {t: (256, 256, 64) if t == "cartpole" else (512, 512, 128) for t in TASK_ORDER}  # Table 5
POLICY_HIDDEN = {t: (256, 256, 256) if t in ("ant", "humanoid") else (256, 256) for t in TASK_ORDER}  # T. 3
DIMS = {"cartpole": (5, 1, 3), "hopper": (11, 3, 1), "walker2d": (17, 6, 1), "halfcheetah": (17, 6, 1),
        "ant": (105, 8, 1), "humanoid": (348, 17, 1)}  # Table 3: state, action, context dims
CONTEXTS = {t: 8 if t == "cartpole" else 4 for t in TASK_ORDER}  # Table 5 "Number of context"
NEGATIVES = {t: 7 if t == "cartpole" else 3 for t in TASK_ORDER}  # Table 5 "Number of negatives"


def _widths(net: nn.Module) -> list[int]:
    """Output widths of a network's Linear layers, in order."""
    return [m.out_features for m in net.modules() if isinstance(m, nn.Linear)]


@pytest.mark.parametrize("task", TASK_ORDER)
def test_encoder_shape_is_table_5(task):
    shape = encoder_shape(task)
    assert tuple(shape.hidden) == ENCODER_HIDDEN[task] and shape.latent == EMBEDDING[task], shape


@pytest.mark.parametrize("task", TASK_ORDER)
def test_task_dims_and_policy_hidden_are_table_3(task):
    spec = TASKS[task]
    assert (spec.obs_dim, spec.act_dim, spec.context_dim) == DIMS[task]
    env = make_env(task)  # and the environment really has them (gymnasium's v5 MuJoCo tasks)
    try:
        assert (env.observation_space.shape, env.action_space.shape, len(env.context)) == (
            (DIMS[task][0],), (DIMS[task][1],), DIMS[task][2])
    finally:
        env.close()
    assert tuple(spec.hidden) == POLICY_HIDDEN[task]
    for algo in ("bcpo", "dr", "sac"):  # the resolved run config every algorithm trains with
        assert tuple(make_run_config(algo, task, 0, 1000).sac.hidden) == POLICY_HIDDEN[task], algo


@pytest.mark.parametrize("task", TASK_ORDER)
def test_the_built_bcpo_agent_has_table_5s_networks(task):
    """The networks BCPO actually trains: the window encoder's layers end in 2 x embedding (mean, log
    sigma), the actor's and critics' hidden layers are Table 3's, and its other Table 5 settings."""
    cfg = make_run_config("bcpo", task, 0, 1000)
    agent = ALGOS["bcpo"].build(cfg, TASKS[task], torch.device("cpu"))
    assert _widths(agent.encoder) == [*ENCODER_HIDDEN[task], 2 * EMBEDDING[task]]
    assert {type(m) for m in agent.encoder.modules()} >= {nn.GELU} and any(
        isinstance(m, nn.LayerNorm) for m in agent.encoder.modules())
    assert agent.latent == EMBEDDING[task] and agent.W.shape == (EMBEDDING[task], EMBEDDING[task])
    widths = _widths(agent.sac.actor)
    assert tuple(widths[:len(POLICY_HIDDEN[task])]) == POLICY_HIDDEN[task], widths
    assert len(widths) - len(POLICY_HIDDEN[task]) <= 2, widths  # then only the output head(s)
    first = next(m for m in agent.sac.actor.modules() if isinstance(m, nn.Linear))
    assert first.in_features == DIMS[task][0] + EMBEDDING[task]  # SAC on (s, z)
    # the twin critic (fused: weights of shape (2, in, out)) has the same hidden layers, on (s, z, a)
    ws = [w for n, w in agent.sac.critic.named_parameters() if n.endswith("weight")]
    assert [w.shape[-1] for w in ws] == [*POLICY_HIDDEN[task], 1], [tuple(w.shape) for w in ws]
    assert ws[0].shape[-2] == DIMS[task][0] + EMBEDDING[task] + DIMS[task][1]
    p = cfg.algo_params
    assert p.enc_batch == 128 and (p.beta_start, p.beta_end) == (1e-4, 0.1)
    assert agent.cells.n == CONTEXTS[task] and agent.n_neg == NEGATIVES[task]


@pytest.mark.parametrize("algo", ["mse", "pearl"])
@pytest.mark.parametrize("task", ["ant", "humanoid"])
def test_mse_and_pearl_share_the_backbone_sizes(algo, task):
    """App. "MSE and encoders of PEARL and BCPO are sharing the same backbone" (Table 5's hidden units);
    PEARL's latent is Table 5's embedding dim as well."""
    p = make_run_config(algo, task, 0, 1000).algo_params
    assert tuple(p.encoder_hidden) == ENCODER_HIDDEN[task]
    if algo == "pearl":
        assert p.latent == EMBEDDING[task]
