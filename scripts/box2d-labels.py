"""PHYRE ball-tier statuses from Box2D itself, for tasks no shared label file covers.

PHYRE's simulator is Box2D 2.3 with fixed settings (see ../shared/phyre/README.md); pybox2d
(`pip install Box2D`, Box2D 2.3.10) rebuilds the same world: bodies in scene order then the red
ball, 6 px per metre, gravity -9.8, density 0.25 on dynamic fixtures, friction 0.5, restitution
0.2, angular damping 0.01, `Step(1/60, 15, 20)` up to 1000 times, SOLVED once the goal has
touched for 180 consecutive steps (two balls: centres closer than r1 + r2 + 0.1 px; otherwise a
touching Box2D contact). It reproduces PHYRE's own labels action for action.

    python scripts/box2d-labels.py TASKS_JSON ACTIONS_JSON FIRST-LAST ACTIONS OUT_JSON
    python scripts/box2d-labels.py TASKS_JSON ACTIONS_JSON --check LABELS_JSON [VELOCITY_ITERATIONS]

TASKS_JSON and ACTIONS_JSON are ../shared/phyre/ball_tasks.json and actions_10k.json; FIRST-LAST
are task positions within each template (e.g. 10-19); OUT_JSON gets labels_dev.json's format,
for `rpin phyre-agree --labels OUT_JSON` (an existing OUT_JSON is not overwritten). --check
recomputes every status of LABELS_JSON (e.g. ../shared/phyre/labels_dev.json), counts the
equal ones and prints `rpin phyre-agree`'s solved counts and F1 per template; with
VELOCITY_ITERATIONS (PHYRE: 15) Box2D runs that many instead, which measures how far Box2D's
own solved set moves with its solver's convergence (the yardstick for a different engine).
"""
import json
import math
import os
import sys

import numpy as np
from Box2D import b2BodyDef, b2CircleShape, b2FixtureDef, b2PolygonShape, b2World
from Box2D import b2_dynamicBody, b2_staticBody

PPM = 6.0


def build(task, ball):
    world = b2World(gravity=(0, -9.8), doSleep=True)
    bodies = []
    for b in task['bodies'] + ([ball] if ball else []):
        dyn = b['body_type'] == 'dynamic'
        body = world.CreateBody(b2BodyDef(
            type=b2_dynamicBody if dyn else b2_staticBody,
            position=(b['position'][0] / PPM, b['position'][1] / PPM),
            angle=b['angle'], angularDamping=0.01, linearDamping=0.0))
        for s in b['shapes']:
            if s['type'] == 'circle':
                shape = b2CircleShape(radius=s['radius'] / PPM)
            else:
                shape = b2PolygonShape(vertices=[(x / PPM, y / PPM) for x, y in s['vertices']])
            body.CreateFixture(b2FixtureDef(shape=shape, density=0.25 if dyn else 0.0,
                                            friction=0.5, restitution=0.2))
        bodies.append(body)
    return world, bodies


def seg_dist(p, a, b):
    ax, ay = b[0] - a[0], b[1] - a[1]
    t = max(0.0, min(1.0, ((p[0] - a[0]) * ax + (p[1] - a[1]) * ay) / (ax * ax + ay * ay)))
    return math.hypot(p[0] - a[0] - t * ax, p[1] - a[1] - t * ay)


def occludes(c, r, body):
    """PHYRE's occlusion test of a ball against one body (1e-5 px tolerance)."""
    ca, sa = math.cos(body['angle']), math.sin(body['angle'])
    px, py = body['position']
    for s in body['shapes']:
        if s['type'] == 'circle':
            if math.hypot(c[0] - px, c[1] - py) + 1e-5 < r + s['radius']:
                return True
            continue
        v = [(ca * x - sa * y + px, sa * x + ca * y + py) for x, y in s['vertices']]
        n = len(v)
        inside = all((v[(i + 1) % n][0] - v[i][0]) * (c[1] - v[i][1])
                     - (v[(i + 1) % n][1] - v[i][1]) * (c[0] - v[i][0]) > 0 for i in range(n))
        if inside or min(seg_dist(c, v[i], v[(i + 1) % n]) for i in range(n)) + 1e-5 < r:
            return True
    return False


def red_ball(task, action):
    """PHYRE's action mapping (float32), or None for INVALID_INPUT."""
    a = np.array(action, dtype=np.float32)
    if (a < 0).any() or (a > 1).any():
        return None
    x, y = a[0] * np.float32(255), a[1] * np.float32(255)
    r = np.float32(2) + a[2] * np.float32(30)
    if not (r <= x <= 256 - r and r <= y <= 256 - r):
        return None
    radius, cx, cy = round(float(r)), int(x), int(y)
    if any(occludes((cx, cy), radius, b) for b in task['bodies']):
        return None
    return {'body_type': 'dynamic', 'position': [cx, cy], 'angle': 0.0,
            'shapes': [{'type': 'circle', 'radius': radius}]}


def touching(task, bodies, i, j):
    bi, bj = task['bodies'][i], task['bodies'][j]
    if all(len(b['shapes']) == 1 and b['shapes'][0]['type'] == 'circle' for b in (bi, bj)):
        d = (bodies[i].position - bodies[j].position).length * PPM
        return d < bi['shapes'][0]['radius'] + bj['shapes'][0]['radius'] + 0.1
    return any(e.other == bodies[j] and e.contact.touching for e in bodies[i].contacts)


def status(task, action, velocity_iterations=15):
    """PHYRE's code: 1 SOLVED, -1 NOT_SOLVED, 0 INVALID_INPUT."""
    ball = red_ball(task, action)
    if ball is None:
        return 0
    world, bodies = build(task, ball)
    g1, g2 = task['goal']['body1'], task['goal']['body2']
    streak = 0
    for _ in range(1000):
        world.Step(1 / 60, velocity_iterations, 20)
        streak = streak + 1 if touching(task, bodies, g1, g2) else 0
        if streak >= 180:
            return 1
    return -1


def main(argv):
    check = len(argv) in (5, 6) and argv[3] == '--check'
    if len(argv) != 6 and not check:
        sys.exit(__doc__)
    iterations = 15
    if check and len(argv) == 6:
        if not argv[5].isdigit() or not 1 <= int(argv[5]) <= 1000:
            print(f'VELOCITY_ITERATIONS must be a whole number from 1 to 1000, not {argv[5]!r}', file=sys.stderr)
            sys.exit(2)
        iterations = int(argv[5])
    tasks = {t['task_id']: t for t in json.load(open(argv[1]))['tasks']}
    actions = json.load(open(argv[2]))['actions']
    if check:
        ref = json.load(open(argv[4]))['tasks']
        n = same = 0
        counts = {}  # template -> [S->S, S->N, N->S]
        for tid in sorted(ref):
            c = counts.setdefault(tid.split(':')[0], [0, 0, 0])
            for k, want in enumerate(ref[tid]):
                got = status(tasks[tid], actions[k], iterations)
                n += 1
                same += got == want
                if want == 1:
                    c[0 if got == 1 else 1] += 1
                elif got == 1:
                    c[2] += 1
        f1 = lambda c: 2 * c[0] / max(1, 2 * c[0] + c[1] + c[2])
        print('template  S->S  S->N  N->S  F1_solved')
        for t, c in sorted(counts.items()):
            print(f'{t}    {c[0]:4d}  {c[1]:4d}  {c[2]:4d}  {f1(c):.3f}')
        total = [sum(c[i] for c in counts.values()) for i in range(3)]
        print(f'{same} of {n} statuses equal to {argv[4]} ({iterations} velocity iterations); '
              f'solved F1 {f1(total):.4f}')
        return
    lo, hi = map(int, argv[3].split('-'))
    count = int(argv[4])
    out = argv[5]
    if os.path.exists(out):
        sys.exit(f'{out} exists: not overwritten')
    ids = sorted(t for t in tasks if lo <= tasks[t]['position_in_template'] <= hi)
    labels = {}
    for tid in ids:
        labels[tid] = [status(tasks[tid], actions[k]) for k in range(count)]
        print(tid, labels[tid].count(1), 'solved', file=sys.stderr)
    meta = {'source': 'scripts/box2d-labels.py: pybox2d (Box2D 2.3.10) rebuild of PHYRE 0.2.2 ball-tier '
                      'worlds; codes 1 SOLVED, -1 NOT_SOLVED, 0 INVALID_INPUT',
            'positions_in_template': [lo, hi], 'actions': f'first {count} of actions_10k.json',
            'task_ids': ids}
    with open(out + '.tmp', 'w') as f:
        json.dump({'meta': meta, 'tasks': labels}, f, separators=(',', ':'))
    os.replace(out + '.tmp', out)


if __name__ == '__main__':
    main(sys.argv)
