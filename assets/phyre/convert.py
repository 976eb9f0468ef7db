#!/usr/bin/env python3
"""Build the shipped PHYRE ball-tier assets from the reference dump.

Usage: python3 convert.py [SRC_DIR] [OUT_DIR]
  SRC_DIR defaults to /work/shared/phyre, OUT_DIR to this script's folder.

Writes:
  tasks.bin       all 2500 ball-tier tasks in the compact binary format below
  folds_fold0.json  fold 0 of ball_within_template / ball_cross_template
  actions_10k.bin the first 10 000 default actions, 30 000 little-endian f32

tasks.bin (all integers little-endian):
  b"PHYRTSK1"
  u32 n_values, f64[n_values]        value table; every real below is a u16 index
  u8  n_walls, wall bodies (body records, see below)  shared by every task as bodies 0..n_walls-1
  u8  n_templates, per template: u8 len + template id (ascii),
                                  u16 len + goal description (utf-8)
  u16 n_tasks, per task:
      u8 template index, u16 instance number, u8 position_in_template,
      u8 flags (bit0: has_solutions), u8 goal body1, u8 goal body2,
      u8 relation id, u8 n_bodies (non-wall bodies, in scene order after the walls)
      body records
  body record: u8 flags (bit0 dynamic, bits1-3 colour id, bits4-6 shape type id),
      u16 diameter, u16 x, u16 y, u16 angle, u8 n_shapes, shapes:
      u8 kind: 0 circle (u16 radius)
               1 centred box (u16 a, u16 b): vertices (a,b) (-a,b) (-a,-b) (a,-b)
               2 polygon: u8 n, n x (u16 x, u16 y)
Values are kept as exact f64, so the decoded scene is bit-identical to the dump.
"""
import json
import os
import struct
import sys

SRC = sys.argv[1] if len(sys.argv) > 1 else '/work/shared/phyre'
OUT = sys.argv[2] if len(sys.argv) > 2 else os.path.dirname(os.path.abspath(__file__))


def main():
    data = json.load(open(os.path.join(SRC, 'ball_tasks.json')))
    tasks = data['tasks']
    values, index = [], {}

    def vi(v):
        v = float(v)
        key = struct.pack('<d', v)
        if key not in index:
            index[key] = len(values)
            values.append(v)
        return struct.pack('<H', index[key])

    def body_rec(b):
        flags = (1 if b['body_type'] == 'dynamic' else 0) | (b['color_id'] << 1) | (b['shape_type_id'] << 4)
        out = bytes([flags]) + vi(b['diameter']) + vi(b['position'][0]) + vi(b['position'][1]) + vi(b['angle'])
        out += bytes([len(b['shapes'])])
        for s in b['shapes']:
            if s['type'] == 'circle':
                out += bytes([0]) + vi(s['radius'])
                continue
            v = s['vertices']
            a, c = v[0]
            if len(v) == 4 and v == [[a, c], [-a, c], [-a, -c], [a, -c]]:
                out += bytes([1]) + vi(a) + vi(c)
            else:
                out += bytes([2, len(v)])
                for x, y in v:
                    out += vi(x) + vi(y)
        return out

    walls = [b for b in tasks[0]['bodies'] if b['is_wall']]
    assert [b['index'] for b in walls] == [0, 1, 2, 3]
    wall_json = [json.dumps(b, sort_keys=True) for b in walls]
    templates = sorted({t['template_id'] for t in tasks})
    descs = {t['template_id']: t['description'] for t in tasks}

    body = bytes([len(walls)]) + b''.join(body_rec(b) for b in walls)
    body += bytes([len(templates)])
    for tid in templates:
        d = descs[tid].encode()
        body += bytes([len(tid)]) + tid.encode() + struct.pack('<H', len(d)) + d
    body += struct.pack('<H', len(tasks))
    for t in tasks:
        bs = t['bodies']
        assert [json.dumps(b, sort_keys=True) for b in bs[:4]] == wall_json
        assert not any(b['is_wall'] for b in bs[4:])
        assert t['description'] == descs[t['template_id']]
        assert t['phantom_shape'] is None and t['width'] == 256 and t['height'] == 256
        g = t['goal']
        body += bytes([templates.index(t['template_id'])]) + struct.pack('<H', int(t['instance']))
        body += bytes([t['position_in_template'], 1 if t['has_solutions'] else 0,
                       g['body1'], g['body2'], g['relation_id'], len(bs) - 4])
        for b in bs[4:]:
            body += body_rec(b)
    assert len(values) < 65536
    blob = b'PHYRTSK1' + struct.pack('<I', len(values)) + b''.join(struct.pack('<d', v) for v in values) + body
    open(os.path.join(OUT, 'tasks.bin'), 'wb').write(blob)

    folds = json.load(open(os.path.join(SRC, 'folds.json')))['folds']
    f0 = {}
    for setup in ('ball_within_template', 'ball_cross_template'):
        f = [x for x in folds[setup] if x['fold'] == 0][0]
        f0[setup] = {k: f[k] for k in ('train', 'dev', 'test')}
    f0['meta'] = {'source': 'phyre 0.2.2 phyre.get_fold(setup, 0); ids in phyre order; dev is carved out of train'}
    json.dump(f0, open(os.path.join(OUT, 'folds_fold0.json'), 'w'), separators=(',', ':'))

    acts = json.load(open(os.path.join(SRC, 'actions_10k.json')))['actions']
    assert len(acts) == 10000
    raw = b''.join(struct.pack('<3f', *a) for a in acts)
    # The decimals are shortest f32 reprs: packing them as f32 is exact.
    assert all(0.0 <= x <= 1.0 for a in acts for x in a)
    open(os.path.join(OUT, 'actions_10k.bin'), 'wb').write(raw)
    print('values', len(values), 'tasks.bin', len(blob), 'bytes')


if __name__ == '__main__':
    main()
