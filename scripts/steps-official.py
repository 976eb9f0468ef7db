"""Re-runs a parity folder's three official training steps in PyTorch (the official code, at a
chosen float type and thread count) and compares with its steps.safetensors under the parity
README's tolerances: how far PyTorch itself lands from the fixture.

Usage: python3 scripts/steps-official.py OFFICIAL_CHECKOUT PARITY_DIR f32|f64 THREADS [OUT_DIR]
  e.g. python3 scripts/steps-official.py ../RPIN ../shared/parity/simb_seed0 f64 2
Needs torch, torchvision, yacs, numpy and safetensors. With OUT_DIR it also writes a copy of the
folder whose steps.safetensors holds PyTorch's result, for `rpin parity OUT_DIR --steps`; K=1 or
K=2 in the environment stops after that many steps."""
import os, sys, json, shutil, torch, numpy as np
from safetensors.numpy import load_file, save_file
root, fx, dtype, threads = sys.argv[1], sys.argv[2], sys.argv[3], int(sys.argv[4])
out_dir = sys.argv[5] if len(sys.argv) > 5 else None
dt = {'f32': torch.float32, 'f64': torch.float64}[dtype]
torch.set_num_threads(threads)
sys.path.insert(0, root)
from rpin.utils.config import _C as C
import rpin.trainer as tr
# The official loss moves two tensors to 'cuda'; they go to the loss's own device instead.
src = open(os.path.join(root, 'rpin/trainer.py')).read().replace(".to('cuda')", ".to(loss.device)")
exec(compile(src, 'trainer_patched', 'exec'), tr.__dict__)
from rpin.models import rpcin
cfg = json.load(open(f'{fx}/config.json'))
C.merge_from_file(os.path.join(root, 'configs', cfg['official_config_file'].split('configs/')[-1]))
C.freeze()
sj = json.load(open(f'{fx}/steps.json'))
model = rpcin.Net()
model.load_state_dict({k: torch.from_numpy(v.copy()) for k, v in load_file(f'{fx}/weights.safetensors').items()})
model = model.to(dt)
model.train()
io = load_file(f'{fx}/io.safetensors')
raw = lambda k: torch.from_numpy(io[k].copy())
ten = lambda k: raw(k).to(dt)
ptrain, objs, msz = C.RPIN.PRED_SIZE_TRAIN, C.RPIN.MAX_NUM_OBJS, C.RPIN.MASK_SIZE
b = sj['batch']
labels = {'boxes': ten('gt_boxes')[:, :ptrain], 'valid': ten('valid'),
          'masks': ten('gt_masks')[:, :ptrain] if 'gt_masks' in io else torch.zeros(b, ptrain, objs, msz, msz, dtype=dt),
          'seq_l': ten('seq_label') if 'seq_label' in io else torch.zeros(b, dtype=dt)}
t = tr.Trainer.__new__(tr.Trainer)
t.device = torch.device('cpu'); t.input_size = C.RPIN.INPUT_SIZE
t.ptrain_size, t.ptest_size = C.RPIN.PRED_SIZE_TRAIN, C.RPIN.PRED_SIZE_TEST
t.batch_size = b; t.iterations = sj['start_iteration']; t.max_iters = C.SOLVER.MAX_ITERS
t.fg_correct = t.bg_correct = t.fg_num = t.bg_num = 0
t._setup_loss()
# The two parameter groups of the official train.py.
vae = [p for n, p in model.named_parameters() if 'vae_lstm' in n]
rest = [p for n, p in model.named_parameters() if 'vae_lstm' not in n]
t.optim = torch.optim.Adam([{'params': vae, 'weight_decay': 0.0}, {'params': rest}],
                           lr=C.SOLVER.BASE_LR, weight_decay=C.SOLVER.WEIGHT_DECAY)
steps = sj['steps'][:int(os.environ.get('K', len(sj['steps'])))]
worst_loss = 0.0
for s in steps:
    t._adjust_learning_rate()
    t.optim.zero_grad()
    out = model(ten('images'), ten('rois'), num_rollouts=ptrain, g_idx=raw('g_idx'), phase='train')
    loss = t.loss(out, labels, 'train')
    loss.backward()
    t.optim.step()
    t.iterations += b
    rel = abs(loss.item() - s['loss']) / abs(s['loss'])
    worst_loss = max(worst_loss, rel)
    print(f"step {s['step']} loss {loss.item():.7f} fixture {s['loss']:.7f} relative_diff {rel:.2e} (tolerance 1e-4)")
sd = {k: v.detach().double().numpy() for k, v in model.state_dict().items()}
if len(steps) == len(sj['steps']):
    st = load_file(f'{fx}/steps.safetensors')
    norms = json.load(open(f'{fx}/grads.json'))['norms']
    zero = {k for k, n in norms.items() if n.get('absmax') is not None and n['absmax'] < 1e-6}
    wp = max((np.abs(sd[k[6:]] - v).max(), k[6:]) for k, v in st.items() if k.startswith('param.') and k[6:] not in zero)
    wb = max((np.abs(sd[k[9:]] - v).max(), k[9:]) for k, v in st.items() if k.startswith('bn_after.'))
    print(f"torch {torch.__version__} {dtype}, {threads} threads: worst step loss {worst_loss:.2e} (1e-4), "
          f"parameter {wp[0]:.3e} {wp[1]} (2e-3), running statistic {wb[0]:.3e} {wb[1]} (2e-3)")
if out_dir:
    os.makedirs(out_dir, exist_ok=True)
    for f in os.listdir(fx):
        if f not in ('steps.json', 'steps.safetensors'):
            shutil.copy(f'{fx}/{f}', out_dir)
    names = {n for n, _ in model.named_parameters()}
    save_file({('param.' if k in names else 'bn_after.') + k: np.ascontiguousarray(v.astype(np.float32))
               for k, v in sd.items() if 'num_batches' not in k}, f'{out_dir}/steps.safetensors')
    json.dump(dict(sj, steps=steps), open(f'{out_dir}/steps.json', 'w'))
