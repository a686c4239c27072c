"""Diagnostic (docs/learning.md): can the S25 observation imitate greedy? Supervised BC of an MLP actor."""
import time

import numpy as np
import torch
torch.set_num_threads(1)
from sitl.model.scenario import load
from controller.env import RescueEnv
from controller.baselines import make_policy, SlotContext
from controller.observation import encode_decision, decode_action
from controller.evaluate import run_episodes, interval
from policies.nets import AgentMLP
scn = load("paper-fig9"); K = scn.k_max
def collect(n, first):
    O, A, M = [], [], []
    env = RescueEnv(scn, n, 0, first_world=first); pol = make_policy("greedy")
    while True:
        ctx = env.context(); d = pol(ctx)
        O.append(ctx.obs); A.append(encode_decision(d, K)); M.append(ctx.mask)
        r = env.step(d)
        if r.done: break
    return np.concatenate(O).astype(np.float32), np.concatenate(A).astype(np.float32), np.concatenate(M)
O, A, M = collect(1000, 10**6); Ov, Av, Mv = collect(200, 2*10**6)
print(O.shape, A.shape, "share dist", np.round(np.percentile((A[..., -1]+1)/2, [10, 50, 90]), 3))
U, N = O.shape[1], O.shape[2]
net = AgentMLP(U, N, A.shape[-1], 256); opt = torch.optim.Adam(net.parameters(), lr=1e-3)
To, Ta = torch.from_numpy(O.transpose(1,0,2).copy()), torch.from_numpy(A.transpose(1,0,2).copy())
Vo = torch.from_numpy(Ov.transpose(1,0,2).copy())
rng = np.random.default_rng(0); t0 = time.time()
for step in range(4001):
    idx = torch.from_numpy(rng.integers(0, O.shape[0], 512))
    loss = (torch.tanh(net(To[:, idx])) - Ta[:, idx]).pow(2).mean()
    opt.zero_grad(); loss.backward(); opt.step()
    if step % 1000 == 0:
        with torch.no_grad():
            x = torch.tanh(net(Vo)).numpy().transpose(1,0,2)
        d = decode_action(x, Mv); g = decode_action(Av, Mv)
        print(step, round(loss.item(), 4), "target agree", round(float((d.target == g.target).mean()), 3),
              "share mae", round(float(np.abs(d.local_share - g.local_share).mean()), 3), round(time.time()-t0, 1))
def pol_factory(first):
    def pol(ctx):
        with torch.no_grad():
            x = torch.tanh(net(torch.from_numpy(ctx.obs.transpose(1,0,2).copy()))).numpy().transpose(1,0,2)
        return decode_action(x, ctx.mask)
    return pol
ep = run_episodes(scn, pol_factory, 200, 1000)
print("BC-MLP P3", interval(ep.p3_cost), "lat", interval(ep.latency_s)["mean"], "compl", ep.completion_rate.mean())
