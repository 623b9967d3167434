"""Maps and observations as PyG graphs: SemanticMap <-> Data / HeteroData, observation -> Batch, logits -> [B, N]."""

from pathlib import Path

import pytest
import torch
from conftest import TINY_WORLD
from torch_geometric.data import Data, HeteroData
from torch_geometric.nn import GCNConv

from keys_rl import SemanticMapEnv
from keys_rl.errors import KeysRLError
from keys_rl.nn import GCNLayer, gcn_norm, graph_tensors, hetero_inputs, pyg_data, to_dense_logits, to_pyg_batch
from keys_rl.world import MapFormatError, load_map
from keys_rl.world.maps.pyg import EDGE_TYPES, NODE_TYPES, from_pyg, to_pyg

ROOT = Path(__file__).resolve().parent.parent
MAPS = ["apartment.json", "generated_env0.json"]


@pytest.mark.parametrize("name", MAPS)
@pytest.mark.parametrize("hetero", [False, True])
def test_map_files_survive_the_round_trip_through_pyg(name, hetero, vectors):
    smap = load_map(ROOT / "examples" / name, "paper")
    data = to_pyg(smap, vectors=vectors, hetero=hetero)
    assert isinstance(data, HeteroData if hetero else Data)
    assert from_pyg(data, "paper").to_dict() == smap.to_dict()  # ids, classes, rooms, positions, lengths, order
    if not hetero:
        assert data.is_undirected() and data.num_nodes == smap.num_nodes
        assert data.num_edges == 2 * (smap.edges.shape[1] + smap.visibility.shape[1])
        assert torch.equal(data.x, vectors[data.node_class]) and int(data.node_type.sum()) == smap.num_landmarks
        kinds = data.node_type[data.edge_index]  # (source type, destination type) of every edge
        for k, (src, _, dst) in enumerate(EDGE_TYPES):
            assert bool((kinds[:, data.edge_type == k] == torch.tensor([[NODE_TYPES.index(src)],
                                                                         [NODE_TYPES.index(dst)]])).all())
    else:
        assert (data["pose"].num_nodes, data["landmark"].num_nodes) == (smap.num_poses, smap.num_landmarks)
        assert data["pose", "sees", "landmark"].edge_index.shape[1] == smap.visibility.shape[1]


def test_a_map_file_through_gcnconv_is_the_env_layout_through_gcn_layer(vectors):
    """The same map reached two ways (file -> Data -> PyG's GCNConv; file -> layout -> keys_rl's GCNLayer)."""
    smap = load_map(ROOT / "examples" / "apartment.json", "paper")
    data, layout = to_pyg(smap, vectors=vectors), smap.to_layout()
    torch.manual_seed(0)
    layer = GCNLayer(vectors.shape[1], 16)
    layer.bias.data.normal_()
    conv = GCNConv(vectors.shape[1], 16)
    conv.load_state_dict(layer.state_dict())
    ref = layer(vectors[layout["node_class"]], layout["edge_index"], layout["edge_mask"])[0]
    assert torch.allclose(conv(data.x, data.edge_index), ref, atol=1e-5)


def test_from_pyg_names_what_is_missing_and_refuses_what_breaks_the_format(vectors):
    data = to_pyg(load_map(ROOT / "examples" / "apartment.json", "paper"), vectors=vectors)
    del data.classes
    with pytest.raises(KeysRLError, match="no 'classes' attribute"):
        from_pyg(data)
    data = to_pyg(load_map(ROOT / "examples" / "apartment.json", "paper"), vectors=vectors)
    first, second = (data.node_type == 1).nonzero()[:2, 0].tolist()  # two landmarks
    data.edge_index = torch.cat([data.edge_index, torch.tensor([[first], [second]])], 1)
    with pytest.raises(MapFormatError):
        from_pyg(data)


def test_graph_tensors_hold_the_edges_gcn_norm_propagates():
    env = SemanticMapEnv(batch_size=3, seed=0, fresh_layouts=True, world=TINY_WORLD)
    td = env.reset()
    nc, ei, em = td["node_class"], td["edge_index"], td["edge_mask"]
    x, edge_index, node_type = graph_tensors(nc, ei, em, torch.eye(int(nc.max()) + 1))
    tgt, src, _, _ = gcn_norm(ei, em, nc.shape[1])
    assert sorted(zip(edge_index[1].tolist(), edge_index[0].tolist())) == sorted(zip(tgt.tolist(), src.tolist()))
    assert torch.equal(node_type, (nc.reshape(-1) != 0).long()) and x.shape[0] == nc.numel()
    x_dict, edge_dict, nodes = hetero_inputs(x, edge_index, node_type)
    back = [torch.stack([nodes[NODE_TYPES.index(s)][e[0]], nodes[NODE_TYPES.index(d)][e[1]]])
            for (s, _, d), e in edge_dict.items()]
    assert sorted(map(tuple, torch.cat(back, 1).t().tolist())) == sorted(map(tuple, edge_index.t().tolist()))
    assert all(torch.equal(x_dict[name], x[ids]) for name, ids in zip(NODE_TYPES, nodes))


def test_an_observation_batch_converts_each_distinct_map_once(vectors, monkeypatch):
    calls = []
    convert = pyg_data._map_graph
    monkeypatch.setattr(pyg_data, "_map_graph", lambda *a: calls.append(1) or convert(*a))
    fixed = SemanticMapEnv(batch_size=5, seed=0).reset()  # a fixed layout: the same map in every row
    batch = to_pyg_batch(fixed, vectors)
    assert len(calls) == 1 and batch.num_graphs == 5
    calls.clear()
    fresh = SemanticMapEnv(batch_size=3, seed=0, fresh_layouts=True, world=TINY_WORLD).reset()
    batch = to_pyg_batch(fresh, vectors)
    assert len(calls) == 3
    for b, data in enumerate(batch.to_data_list()):  # every graph is its row: nodes, edges, target, mask
        assert torch.equal(data.slot, fresh["node_mask"][b].nonzero().squeeze(-1))
        assert torch.equal(data.action_mask, fresh["action_mask"][b][data.slot])
        assert torch.equal(data.x, vectors[fresh["node_class"][b][data.slot]])
        assert int(data.target) == int(fresh["target"][b]) and torch.equal(data.target_x[0], vectors[data.target[0]])
        assert data.num_edges == 2 * int(fresh["edge_mask"][b].sum())
    with pytest.raises(KeysRLError, match="batch of size"):
        to_pyg_batch(fresh[0], vectors)


def test_per_node_values_go_back_to_the_env_layout_with_masked_slots_filled(vectors):
    td = SemanticMapEnv(batch_size=4, seed=1, fresh_layouts=True, world=TINY_WORLD).reset()
    td["action_mask"][0, :3] = False
    batch = to_pyg_batch(td, vectors)
    dense = to_dense_logits(batch.slot.float(), batch, td["node_class"].shape[1], fill=-1.0)
    slots = torch.arange(td["node_class"].shape[1]).float().expand_as(dense)
    assert torch.equal(dense, torch.where(td["action_mask"], slots, -1.0))
