"""CACOM's live-row path: the agent's features, communication steps and prediction loss, computed for
live agents only, equal the computation over every agent (values and gradients)."""
import pytest
import torch

from tests.training.test_cacom import A, E, H, N, agent_net, agents_batch


def all_rows_step(net, feat, mask, h, init, live):
    """The communication step computed for every receiver, live or not (the code before the live-row
    path), keeping h where not live: the reference for the live rows."""
    h = torch.where(init.unsqueeze(-1), torch.zeros_like(h), h)
    request = net.make_request(feat, h)
    reply = net.respond(feat, mask, request)
    cand = net.candidates(live, feat.shape[:-3])
    link = net.links(feat, mask, request, cand)
    msg = net.messages(reply, link)
    q, h_new = net.receive(feat, mask, msg, link, h)
    return {"q": q, "h": torch.where(live.unsqueeze(-1), h_new, h), "request": request, "reply": reply,
            "link": link, "cand": cand, "msg": msg}


@pytest.mark.parametrize("bits", [2, 0])
@pytest.mark.parametrize("gate_open", [True, False])
def test_only_live_receivers_are_computed_and_match_computing_every_receiver(gate_open, bits):
    """4 worlds x 4 steps with random liveness, one step where nobody is live and two episode starts: the
    sequence's Q (live agents), states, links and messages, and the gradients of a loss on them with
    respect to h0 and every parameter (the quantisers' step sizes included), equal the all-receivers
    computation's (quantised messages, and unquantised with ``bits=0``)."""
    net = agent_net(bits=bits)
    net.gate_open.fill_(gate_open)
    with torch.no_grad():  # a gate that prunes some links and keeps others
        net.gate.out.bias.zero_()
        net.gate.out.weight.mul_(10.0)
    g = torch.Generator().manual_seed(7)
    steps = []
    for t in range(4):
        s = agents_batch(b=4, seed=10 + t)
        s["active"] = torch.rand(4, N, generator=g) < 0.5
        s["valid"] = torch.rand(4, N, generator=g) < 0.8
        steps.append(s)
    steps[1]["active"][:] = False  # nobody live anywhere
    steps[2]["active"][0] = True
    steps[2]["valid"][0] = True  # world 0 every agent live
    seq = {k: torch.stack([s[k] for s in steps], 1) for k in steps[0]}
    is_init = torch.tensor([[True, False, True, False]] + [[True, False, False, False]] * 3)
    live = seq["valid"] & seq["active"]
    weights = {k: torch.randn(*shape, generator=g) for k, shape in
               (("q", (4, 4, N, A)), ("h", (4, N, H)), ("msg", (4, 4, N, N, 20)))}

    def loss_and_grads(parts, h0):
        loss = ((parts["q"] * live.unsqueeze(-1) * weights["q"]).sum() + (parts["h_last"] * weights["h"]).sum()
                + (parts["msg"] * weights["msg"]).sum())
        params = [p for p in net.parameters() if p.requires_grad]
        return torch.autograd.grad(loss, [h0, *params], allow_unused=True)

    h0 = torch.randn(4, N, H, generator=g, requires_grad=True)
    parts = net.sequence_parts(seq, h0, is_init)
    got = loss_and_grads(parts, h0)
    # the reference: the same features, the recurrence over every receiver
    tok, mask = net.tokens(seq)
    feat = net.encode(tok, mask)
    h, outs = h0, []
    for t in range(4):
        o = all_rows_step(net, feat[:, t], mask[:, t], h, is_init[:, t:t + 1].expand(4, N), live[:, t])
        h = o["h"]
        outs.append(o)
    ref = {k: torch.stack([o[k] for o in outs], 1) for k in outs[0]}
    ref["h_last"] = h
    want = loss_and_grads(ref, h0)
    lv = live.unsqueeze(-1)
    assert torch.allclose(parts["q"] * lv, ref["q"] * lv, atol=1e-6)
    assert (parts["q"][~live] == 0).all()
    assert torch.allclose(parts["h"], ref["h"], atol=1e-6) and torch.allclose(parts["h_last"], ref["h_last"], atol=1e-6)
    assert torch.equal(parts["link"], ref["link"]) and torch.equal(parts["cand"], ref["cand"])
    assert torch.allclose(parts["msg"], ref["msg"], atol=1e-6)
    assert torch.allclose(parts["request"] * lv, ref["request"] * lv, atol=1e-6)
    if not gate_open:
        assert ref["link"].sum() < ref["cand"].sum()  # the gate pruned something
    assert ref["link"].any()
    names = ["h0"] + [n for n, p in net.named_parameters() if p.requires_grad]
    for name, a, b in zip(names, got, want):
        if b is None:
            assert a is None or not a.any(), name
            continue
        assert a is not None and torch.allclose(a, b, atol=1e-5, rtol=1e-4), name


def test_prediction_loss_on_the_receivers_with_a_live_sender_equals_the_all_receivers_mean():
    """calculate_aux_loss: the mean of (predicted - detached Q)^2 over every (receiver, live sender) pair,
    here computed over all receivers at once (the code before the row path), and its gradients."""
    from spacemarl.algorithms.cacom import CACOM
    net = agent_net()
    g = torch.Generator().manual_seed(3)
    steps = []
    for t in range(3):
        s = agents_batch(b=3, seed=20 + t)
        s["active"] = torch.rand(3, N, generator=g) < 0.5
        steps.append(s)
    steps[1]["active"][0] = False  # world 0 at step 1: nobody live
    seq = {k: torch.stack([s[k] for s in steps], 1) for k in steps[0]}
    parts = net.sequence_parts(seq, torch.randn(3, N, H, generator=g), torch.zeros(3, 3, dtype=torch.bool))
    got = CACOM.prediction_loss(net, parts)
    pred = net.predict_others(parts["feat"], parts["mask"], parts["msg"], parts["link"])  # [E, T, N, N, A]
    pairs = parts["cand"].unsqueeze(-1).expand_as(pred)
    target = parts["q"].detach().unsqueeze(-3).expand_as(pred)
    want = ((pred - target) ** 2)[pairs].mean()
    assert pairs.any() and not pairs.all()
    assert torch.allclose(got, want, rtol=1e-5)
    params = [p for p in net.parameters() if p.requires_grad]
    for a, b in zip(torch.autograd.grad(got, params, retain_graph=True, allow_unused=True),
                    torch.autograd.grad(want, params, allow_unused=True)):
        assert (a is None and b is None) or torch.allclose(a, b, atol=1e-6, rtol=1e-4)


def test_only_the_tokens_an_agent_has_are_computed_and_match_computing_every_token(monkeypatch):
    """Compact tokens (models/cacom_agent.py): random sensing over 4 worlds x 5 steps x 3 agents x 7 entities,
    random liveness, a step where nobody senses an entity and non-live rows that sense everything (they
    must not widen S'). S' is the segments plus the most entities a live agent has; Q, states, requests,
    links, messages, the gate's logits, the gate labels' values and the prediction loss, and the
    gradients of a loss on all of them, equal the same network keeping every token (float64)."""
    from types import SimpleNamespace

    from spacemarl.algorithms.cacom import CACOM, CACOMConfig
    from spacemarl.models import cacom_agent
    net = agent_net().double()
    net.gate_open.fill_(False)
    with torch.no_grad():  # a gate that prunes some links and keeps others
        net.gate.out.bias.zero_()
        net.gate.out.weight.mul_(10.0)
    g = torch.Generator().manual_seed(11)
    steps = []
    for t in range(5):
        s = agents_batch(b=4, seed=30 + t)
        s["observation"], s["node_features"] = s["observation"].double(), s["node_features"].double()
        s["edge_mask"] = torch.rand(4, N, E, generator=g) < 0.3
        s["active"] = torch.rand(4, N, generator=g) < 0.6
        steps.append(s)
    steps[1]["edge_mask"][:] = False  # nobody senses an entity
    steps[3]["active"][:, 0] = False
    steps[3]["edge_mask"][:, 0] = True  # agent 0 senses every entity where it is not live
    seq = {k: torch.stack([s[k] for s in steps], 1) for k in steps[0]}
    is_init = torch.tensor([[True, False, False, True, False]] * 4)
    live = seq["valid"] & seq["active"]
    sender = torch.randint(0, N, (4, 5), generator=g)
    algo = SimpleNamespace(a=CACOMConfig(), gate_labels=lambda *args: CACOM.gate_labels(algo, *args))
    weights = {k: torch.randn(*shape, generator=g, dtype=torch.float64) for k, shape in
               (("q", (4, 5, N, A)), ("h", (4, 5, N, H)), ("h_last", (4, N, H)), ("msg", (4, 5, N, N, 20)),
                ("request", (4, 5, N, 10)),
                ("gate", (4, 5, N, N, 2)), ("on", (4, 5, N, A)))}
    h0 = torch.randn(4, N, H, generator=g, dtype=torch.float64, requires_grad=True)

    def run():
        parts = net.sequence_parts(seq, h0, is_init)
        cand = parts["cand"]
        on = torch.where(torch.nn.functional.one_hot(sender, N).bool().unsqueeze(-2), cand, parts["link"])
        q_on, _ = net.receive(parts["feat"], parts["mask"], net.messages(parts["reply"], on), on, parts["h_in"],
                              parts["slot"])
        out = {"q": parts["q"] * live.unsqueeze(-1), "h": parts["h"], "h_last": parts["h_last"],
               "request": parts["request"] * live.unsqueeze(-1), "link": parts["link"], "msg": parts["msg"],
               "gate": net.gate(parts["feat"], parts["mask"], parts["request"], parts["slot"]) * cand.unsqueeze(-1),
               "on": q_on * live.unsqueeze(-1), "labels": algo.gate_labels(net, parts, sender)[0],
               "pred": CACOM.prediction_loss(net, parts)}
        loss = sum((out[k] * w).sum() for k, w in weights.items()) + out["pred"]
        params = [p for p in net.parameters() if p.requires_grad]
        return parts, out, torch.autograd.grad(loss, [h0, *params], allow_unused=True)

    parts, got, got_grads = run()
    sensed = (seq["edge_mask"] & torch.cat([live, torch.ones(4, 5, E - N, dtype=torch.bool)], -1).unsqueeze(-2))
    assert parts["feat"].shape[-2] == net.n_segment_tokens + int(sensed.sum(-1)[live].max())
    assert parts["feat"].shape[-2] < net.n_tokens
    monkeypatch.setattr(cacom_agent, "attended_first", lambda mask, rows=None: torch.arange(mask.shape[-1]).expand(
        mask.shape))  # every entity a token, in place
    full, want, want_grads = run()
    assert full["feat"].shape[-2] == net.n_tokens
    assert got["link"].any() and (got["link"] != parts["cand"]).any()  # the gate kept some links, pruned others
    for k in want:
        assert torch.allclose(got[k].double(), want[k].double(), atol=1e-12), k
    names = ["h0"] + [n for n, p in net.named_parameters() if p.requires_grad]
    for name, a, b in zip(names, got_grads, want_grads):
        if b is None:
            assert a is None or not a.any(), name
            continue
        assert a is not None and torch.allclose(a, b, atol=1e-10), name
