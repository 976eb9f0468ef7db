"""Times the official RPIN training step (Trainer.loss + Adam) on the CPU, on random inputs of a
config's shapes, to compare with `rpin bench train` in the same run.

Usage: python3 scripts/bench-official.py OFFICIAL_CHECKOUT CONFIG BATCH STEPS [THREADS]
  e.g. python3 scripts/bench-official.py ../RPIN simb/rpcin.yaml 32 5 2
Needs torch, torchvision, yacs and numpy. The official loss moves two tensors to 'cuda'; they
are moved to the loss's own device instead (in memory; the checkout is not changed)."""
import os, sys, time, torch, numpy as np
root, cfg, batch, steps = sys.argv[1], sys.argv[2], int(sys.argv[3]), int(sys.argv[4])
sys.path.insert(0, root)
from rpin.utils.config import _C as C
import rpin.trainer as tr
src = open(os.path.join(root, 'rpin/trainer.py')).read().replace(".to('cuda')", ".to(loss.device)")
exec(compile(src, 'trainer_patched', 'exec'), tr.__dict__)
from rpin.models import rpcin

torch.set_num_threads(int(sys.argv[5]) if len(sys.argv) > 5 else 2)
C.merge_from_file(os.path.join(root, 'configs', cfg))
C.freeze()
dev = torch.device('cpu')
model = rpcin.Net().to(dev)
model.train()
optim = torch.optim.Adam(model.parameters(), lr=C.SOLVER.BASE_LR, weight_decay=C.SOLVER.WEIGHT_DECAY)
t = tr.Trainer.__new__(tr.Trainer)
t.device = dev; t.input_size = C.RPIN.INPUT_SIZE
t.ptrain_size, t.ptest_size = C.RPIN.PRED_SIZE_TRAIN, C.RPIN.PRED_SIZE_TEST
t.batch_size = batch; t.iterations = 0; t.max_iters = C.SOLVER.MAX_ITERS
t.fg_correct = t.bg_correct = t.fg_num = t.bg_num = 0
t._setup_loss()
N, O, H, W, T = C.RPIN.INPUT_SIZE, C.RPIN.MAX_NUM_OBJS, C.RPIN.INPUT_HEIGHT, C.RPIN.INPUT_WIDTH, C.RPIN.PRED_SIZE_TRAIN
def inputs():
    data = torch.rand(batch, N, 3, H, W)
    c = torch.rand(batch, N, O, 2) * (W - 8) + 4
    xyxy = torch.cat([c - 2, c + 2], -1)
    rois = tr.xyxy_to_rois(xyxy, batch=batch, time_step=N, num_devices=1)
    g = [[i, j, 1] for i in range(O) for j in range(O) if j != i]
    g_idx = torch.tensor(g)[None].repeat(batch, 1, 1)
    labels = {'boxes': torch.rand(batch, T, O, 4), 'valid': torch.ones(batch, O),
              'masks': (torch.rand(batch, T, O, C.RPIN.MASK_SIZE, C.RPIN.MASK_SIZE) > 0.5).float(),
              'seq_l': (torch.rand(batch) > 0.5).float()}
    return data, rois, g_idx, labels
times = []; fw = []; bw = []
for s in range(steps + 1):
    data, rois, g_idx, labels = inputs()
    t0 = time.perf_counter()
    optim.zero_grad()
    out = model(data, rois, num_rollouts=T, g_idx=g_idx, phase='train')
    loss = t.loss(out, labels, 'train')
    tf = time.perf_counter()
    loss.backward()
    tb = time.perf_counter()
    optim.step()
    if s > 0: fw.append(tf - t0); bw.append(tb - tf)
    t.iterations += batch
    if s > 0:
        times.append(time.perf_counter() - t0)
print(f"forward+loss {1e3*np.median(fw):.0f} ms, backward {1e3*np.median(bw):.0f} ms")
print(f"pytorch {cfg} batch {batch}: {batch * len(times) / sum(times):.2f} samples/s (median step {1e3*np.median(times):.0f} ms, {len(times)} steps, torch {torch.__version__}, {torch.get_num_threads()} threads)")
