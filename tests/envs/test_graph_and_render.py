import torch
from PIL import Image

from spacemarl.envs import make_env, to_pyg_batch

from .helpers import step


def test_pyg_batch_matches_dense_graph():
    from torch_geometric.nn import TransformerConv
    env = make_env("cw", n_agents=3, n_obstacles=3, num_envs=4, seed=3, sensing_radius_km=0.9)
    td = env.reset()["agents"]
    batch = to_pyg_batch(td["node_features"], td["node_type"], td["edge_mask"], td["edge_dist"])
    b, n, e = td["edge_mask"].shape
    assert batch.num_graphs == b * n and batch.x.shape == (b * n * e, 6)
    assert batch.edge_index.shape[1] == int(td["edge_mask"].sum()) * n
    src, dst = batch.edge_index
    graph = dst // e
    assert torch.equal(src // e, graph)  # edges stay inside their graph
    assert bool(((dst % e) < n).all())  # only agents receive
    w, view = graph // n, graph % n
    # edge attribute is the distance between the two entities in that world
    assert torch.allclose(batch.edge_attr.squeeze(-1), td["edge_dist"][w, dst % e, src % e])
    x0 = td["node_features"][w, view, src % e]
    assert torch.equal(batch.x[src], x0)
    out = TransformerConv(6, 8, heads=3, concat=False, edge_dim=1)(batch.x, batch.edge_index, batch.edge_attr)
    assert out.shape == (b * n * e, 8)


def test_edges_follow_sensing_radius():
    env = make_env("cw", n_agents=2, n_obstacles=1, num_envs=1, sensing_radius_km=0.5)
    env.reset()
    td = env.set_physical_state(agent_pos=[[[0.0, 0.0], [0.4, 0.0]]], landmark_pos=[[[0.0, 0.49], [0.85, 0.0]]],
                                obstacle_pos=[[[-0.6, 0.0]]], agent_vel=torch.zeros(1, 2, 2))
    mask = td["agents", "edge_mask"][0]
    # entities: a0, a1, g0, g1, o0 ; rows are receiving agents
    assert mask[0].tolist() == [False, True, True, False, False]
    assert mask[1].tolist() == [True, False, False, True, False]


def test_render_png_and_gif(tmp_path):
    env = make_env("cw", n_agents=3, num_envs=2, seed=0)
    env.reset()
    for _ in range(5):
        step(env, torch.randint(0, 5, (2, 3)))
    png = env.render_episode(str(tmp_path / "ep.png"))
    gif = env.render_episode(str(tmp_path / "ep.gif"))
    assert Image.open(png).size[0] > 100
    im = Image.open(gif)
    assert im.n_frames == 6
    assert not [p for p in tmp_path.iterdir() if p.name.startswith("tmp")]  # atomic: no leftovers
