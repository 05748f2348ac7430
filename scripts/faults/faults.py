#!/usr/bin/env python3
"""Fault-injection cases for the multi-process testbed (`cmt run`).

usage: faults.py CASE [--speed N] [--bin PATH] [--keep DIR]
       faults.py --list | --list-ci

Each case runs a scenario with `cmt run` at an accelerated speed, injects one fault — from the scenario's
[[fault]] timeline, or from outside with `cmt fault DIR …` / `cmt ground DIR …` / signals on the pids of
DIR/processes.json — and checks what must follow: the expected event within a bounded time, the defined
response, SPEC section 8 properties (summary.json and the independent ../shared/tools/check_run.py),
a row for every cycle, no crash of any process but the one killed, and the rejoin with ACM.
Prints one JSON line with the result; exit 0 when every expectation held."""
import json, os, re, shutil, subprocess, sys, tempfile, time

HERE = os.path.dirname(os.path.abspath(__file__))
ROOT = os.path.dirname(os.path.dirname(HERE))
CHECKER = os.path.join(ROOT, '..', 'shared', 'tools', 'check_run.py')
SCEN = 'tests/data/fault_cone.toml'   # x starts 2 deg outside a hard 30 deg cone; ACM slews it across

# name: (how, fault or action, t_s, expectations)
#   how: 'timeline' ([[fault]] appended to the scenario), 'fault' (cmt fault from outside), 'ground'
#        (cmt ground from outside, expecting a reply), 'signal' (raw signals from outside)
#   expect: event = regex that must appear in an events.jsonl message at or after t_s, within 'within' s;
#           subst = optional [(old, new), ...] text substitutions turning SCEN into this case's variant
#           (each `old` must occur exactly once)
CASES = {
    'kill_avoid_live': ('fault', 'kill avoid', 40, dict(event=r'process avoid .* died', within=2.0,
                        response='supervisor restarts avoid; detection falls back for the missed result')),
    'kill_detect':    ('timeline', 'kill detect', 40, dict(event=r'detection restarted: resumed from its checkpoint', within=5.0,
                        response='restarted detection resumes from its last checkpoint; skipped cycles are gap rows')),
    'kill_acm':       ('timeline', 'kill acm', 40, dict(event=r'process acm .* died', within=1.0,
                        response='restarted; detection substitutes the missing ACM commands meanwhile')),
    'kill_ivp':       ('timeline', 'kill ivp', 40, dict(event=r'process ivp .* died', within=1.0,
                        response='restarted; detection extrapolates the last vectors meanwhile')),
    'kill_plant':     ('timeline', 'kill plant', 40, dict(event=r'process plant .* died', within=1.0,
                        response='restarted from its last published state')),
    'kill_recorder':  ('timeline', 'kill recorder', 40, dict(event=r'recorder restarted: resumed from its checkpoint', within=2.0,
                        recorder_loses_nothing=True,
                        response='restarted; resumes its files from its last checkpoint (every 8 rows), rewrites the rows since from the topics\' history: no row lost')),
    'stop_plant':     ('timeline', 'stop plant 1.0', 40, dict(event=r'process plant .* stopped', within=1.0,
                        response='reported; detection and the others keep running')),
    'stop_detect':    ('timeline', 'stop detect 0.5', 40, dict(event=r'process detect .* stopped', within=1.0,
                        response='reported; missed cycles are gap rows; no backlog on resume')),
    'stop_acm':       ('timeline', 'stop acm 0.5', 40, dict(event=r'process acm .* stopped', within=1.0,
                        response='reported; detection substitutes the missing ACM commands (rows flagged INPUT_SUBSTITUTED) until it continues')),
    'stop_ivp':       ('timeline', 'stop ivp 0.5', 40, dict(event=r'process ivp .* stopped', within=1.0,
                        response='reported; detection extrapolates the last vectors until it continues')),
    'stop_recorder':  ('timeline', 'stop recorder 0.5', 40, dict(event=r'process recorder .* stopped', within=1.0,
                        recorder_loses_nothing=True,
                        response='reported; the others keep running; on SIGCONT the recorder catches up from its subscriber buffers: no row lost')),
    'stop_avoid':     ('timeline', 'stop avoid 0.5', 40, dict(event=r'avoidance result (missing|due in a skipped)', within=6.0,
                        response='late results discarded; detection fallback (escape or null rate)')),
    'overrun_avoid':  ('timeline', 'overrun avoid 150 2', 40, dict(event=r'finished .* after its deadline: discarded', within=6.0,
                        response='late result discarded by avoidance; detection fallback until the next')),
    'overrun_detect': ('timeline', 'overrun detect 15 3', 40, dict(event=r'detection woke .* late', within=2.0,
                        response='slips counted; skipped cycles are gap rows; no backlog')),
    'drop_acm':       ('timeline', 'drop acm 5', 40, dict(flag=8, within=2.0,
                        response='missing ACM commands substituted (extrapolated), rows flagged INPUT_SUBSTITUTED')),
    'delay_acm':      ('timeline', 'delay acm 3 4', 40, dict(flag=8, within=2.0,
                        response='late commands substituted; the delayed ones are past their epoch and ignored')),
    'duplicate_acm':  ('timeline', 'duplicate acm 5', 40, dict(event=None, within=0,
                        response='harmless: one message per epoch is used')),
    'reorder_ivp':    ('timeline', 'reorder ivp 4', 40, dict(event=None, within=0,
                        response='harmless or substituted: each epoch uses its own vectors')),
    'corrupt_acm_nan': ('timeline', 'corrupt acm nan 3', 40, dict(event=r'ACM command rejected: non-finite', within=1.0,
                        response='rejected, substituted, reported')),
    'corrupt_acm_quat': ('timeline', 'corrupt acm nonunit 3', 40, dict(event=r'ACM command rejected: .*not unit', within=1.0,
                        response='rejected, substituted, reported')),
    'corrupt_acm_past': ('timeline', 'corrupt acm past 2', 40, dict(flag=8, within=2.0,
                        response='a past epoch is never used: substituted')),
    'corrupt_acm_future': ('timeline', 'corrupt acm future 2', 40, dict(flag=8, within=2.0,
                        response='a future epoch is held for its epoch, the current one substituted')),
    'corrupt_ivp_nan': ('timeline', 'corrupt ivp nan 3', 40, dict(event=r'IVP vectors rejected: non-finite', within=1.0,
                        response='rejected, last vectors extrapolated, reported')),
    'corrupt_result': ('timeline', 'corrupt avoid_result nan 1', 30, dict(event=r'avoidance result rejected', within=6.0,
                        response='rejected at its apply epoch; detection fallback until the next result')),
    'corrupt_command': ('timeline', 'corrupt command nan 3', 40, dict(event=None, within=0,
                        response='the controller treats it as missing and extrapolates the last command')),
    'ivp_jump':       ('timeline', 'ivp-jump C1 3', 40, dict(event=r'stale or jumped', within=1.0, truth=False,
                        response='rejected, extrapolated; accepted as real after 2 s of agreement (re-sync); from then on CMT protects the published geometry, so properties against the true one are not expected')),
    'ivp_stale_moving': ('timeline', 'ivp-stale 5', 40, dict(event=r'stale or jumped', within=3.0,
                        subst=[('name = "C1"\ndirection = [0.0, 0.0, 1.0]\n',
                                'name = "C1"\ndirection = [0.0, 0.0, 1.0]\nangular_velocity_deg_s = [0.005, 0.0, 0.0]\n')],
                        response='C1 turning at 0.005 deg/s (too slow for the one-cycle check) goes stale: caught by the track check once it lags 1e-4 rad (at most 2.5 s), the last good set extrapolated; re-sync after 2 s as for a jump')),
    'ground_bad':     ('ground', [('add K11 celestial=NOPE body=X half_angle_deg=5', False, r'unknown inertial vector'),
                                  ('add CONE celestial=C1 body=X half_angle_deg=5', False, r'already exists'),
                                  ('remove CONE', False, r'shaping the avoidance'),
                                  ('ellipsoid RCS rate_deg_s=0,0,0 accel_deg_s2=0.02,0.02,0.04', False, r'is outside \[0.0001, 90\] deg/s'),
                                  ('modify CONE half_angle_deg=200', False, r'shaping the avoidance|not in')], 40,
                       dict(event=None, within=0,
                        response='each rejected with its reason; the table is unchanged')),
    'ground_11th':    ('ground', [('add E%d celestial=C1 body=X half_angle_deg=1 type=DETECT' % i, True, r'added') for i in range(1, 10)]
                                 + [('add E10 celestial=C1 body=X half_angle_deg=1 type=DETECT', False, r'table full')], 40,
                       dict(event=None, within=0, response='ten accepted, the 11th rejected (table full)')),
    'controller_switch': ('ground', [('controller RWA', True, r'RWA active')], 40,
                       dict(event=None, within=0, rejoin=False,
                        response='accepted mid-avoidance; the rate is brought inside the RWA ellipsoid (rows flagged LIMITS_TRANSIENT)')),
    'cpu_load':       ('timeline', 'load 8', 30, dict(event=None, within=0, misses=56,
                        response='busy loops on every CPU; SCHED_FIFO tasks keep (nearly all) their deadlines; properties kept')),
}

# the CI subset (a representative one of each class)
CI = ['kill_avoid_live', 'kill_detect', 'kill_recorder', 'overrun_avoid', 'corrupt_acm_nan', 'ground_bad']


def run_case(name, speed, binary, keep=None):
    how, what, t_s, exp = CASES[name]
    work = keep or tempfile.mkdtemp(prefix=f'fault-{name}-')
    os.makedirs(work, exist_ok=True)
    scen = os.path.join(work, 'scenario.toml')
    text = open(os.path.join(ROOT, SCEN)).read()
    for old, new in exp.get('subst', []):
        if text.count(old) != 1:
            raise SystemExit(f'{name}: {old!r} does not occur exactly once in {SCEN}')
        text = text.replace(old, new)
    if how == 'timeline':
        text += f'\n[[fault]]\nt_s = {t_s}\nfault = "{what}"\n'
    open(scen, 'w').write(text)
    out = os.path.join(work, 'run')
    shutil.rmtree(out, ignore_errors=True)
    t_start = time.time()
    proc = subprocess.Popen([binary, 'run', scen, '--speed', str(speed), '--out', out],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    problems = []
    replies = []
    if how in ('fault', 'ground', 'signal'):
        # wait for scenario time t_s (run.json has t0; the scenario clock runs `speed` times faster)
        deadline = time.time() + 30
        while not os.path.exists(os.path.join(out, 'run.json')) and time.time() < deadline:
            time.sleep(0.05)
        time.sleep(1.5 + t_s / speed)
        if how == 'fault':
            r = subprocess.run([binary, 'fault', out] + what.split(), capture_output=True, text=True)
            if r.returncode != 0:
                problems.append(f'cmt fault failed: {r.stdout} {r.stderr}')
        elif how == 'ground':
            for cmd, accept, pattern in what:
                r = subprocess.run([binary, 'ground', out] + cmd.split(), capture_output=True, text=True)
                replies.append((cmd, r.returncode, r.stdout.strip()))
                ok = (r.returncode == 0) == accept and re.search(pattern, r.stdout)
                if not ok:
                    problems.append(f'`{cmd}`: exit {r.returncode} `{r.stdout.strip()}`, expected '
                                    f'{"accept" if accept else "reject"} matching /{pattern}/')
    so, se = proc.communicate(timeout=900)
    wall = time.time() - t_start
    rc = proc.returncode
    truth = exp.get('truth', True)
    summary = {}
    try:
        summary = json.load(open(os.path.join(out, 'summary.json')))
    except Exception as e:
        problems.append(f'no summary.json: {e}')
    # a run that reached its end: 0, or 4 exactly when summary.json says it was degraded (most
    # faults degrade it: gap rows, avoidance results missing); 1 only where a property may break
    ok_rc = 4 if 'degraded' in summary else 0
    if rc != ok_rc and not (rc == 1 and not truth):
        problems.append(f'cmt run exit {rc} (expected {ok_rc}): {so.strip()} {se.strip()[-300:]}')
    events = []
    try:
        events = [json.loads(l) for l in open(os.path.join(out, 'events.jsonl')) if l.strip()]
    except Exception as e:
        problems.append(f'no events.jsonl: {e}')
    detected_after = None
    # the injection time: the supervisor's or `cmt fault`'s "fault injected" event, else the scheduled time
    inj = [e['t'] for e in events if 'fault injected' in e.get('message', '')]
    if inj:
        t_s = inj[0]
    if exp.get('event'):
        hits = [e for e in events if e['t'] >= t_s - 0.25 and re.search(exp['event'], e.get('message', ''))]
        if not hits:
            problems.append(f'no event matching /{exp["event"]}/ after t = {t_s} s')
        else:
            detected_after = hits[0]['t'] - t_s
            if detected_after > exp['within']:
                problems.append(f'detected after {detected_after:.3f} s > {exp["within"]} s')
    if exp.get('flag'):
        try:
            import csv
            rows = list(csv.DictReader(open(os.path.join(out, 'telemetry.csv'))))
            flagged = [float(r['t']) for r in rows if float(r['t']) >= t_s - 0.25
                       and r['flags'] and int(r['flags']) & exp['flag']]
            if not flagged:
                problems.append(f'no row flagged {exp["flag"]} after t = {t_s} s')
            else:
                detected_after = flagged[0] - t_s
                if detected_after > exp['within']:
                    problems.append(f'flagged after {detected_after:.3f} s > {exp["within"]} s')
        except Exception as e:
            problems.append(f'telemetry unreadable: {e}')
    if summary:
        if truth and not summary.get('properties_ok'):
            problems.append('SPEC section 8 property violated (summary.json)')
        cyc = summary.get('cycles', {})
        if cyc.get('rows') != 5600:
            problems.append(f'{cyc.get("rows")} rows, expected one per cycle (5600)')
        if exp.get('recorder_loses_nothing'):
            # every gap row is a cycle detection reported skipped ("cycles a..b skipped"), none the
            # recorder's own loss
            skipped = 0
            for e in events:
                m = re.search(r'cycles (\d+)\.\.(\d+) skipped', e.get('message', ''))
                if m:
                    skipped += int(m.group(2)) - int(m.group(1))
            if cyc.get('gaps', 0) != skipped:
                problems.append(f'{cyc.get("gaps")} gap rows but {skipped} cycles skipped by detection')
        if 'misses' in exp:
            m = summary['deadline_misses']['detect'] + summary['deadline_misses']['avoid']
            if m > exp['misses']:
                problems.append(f'{m} deadline misses under the fault')
        if exp.get('rejoin', True) and summary.get('rejoin_time_s') is None:
            problems.append('did not rejoin ACM')
    # only the killed process may have died: every other log is free of panics
    killed = what.split()[1] if isinstance(what, str) and what.startswith('kill') else None
    for f in os.listdir(out) if os.path.isdir(out) else []:
        if f.endswith('.log') and f[:-4] != killed:
            t = open(os.path.join(out, f), errors='replace').read()
            if 'panicked' in t:
                problems.append(f'{f}: a panic')
    died = [e['message'] for e in events if 'died' in e.get('message', '')]
    for d in died:
        if killed is None or f'process {killed} ' not in d:
            problems.append(f'unexpected death: {d}')
    chk = ''
    if os.path.exists(CHECKER) and os.path.exists(os.path.join(out, 'telemetry.csv')):
        r = subprocess.run([sys.executable, CHECKER, scen, out] + (['--rejoin'] if exp.get('rejoin', True) else []),
                           capture_output=True, text=True)
        chk = (r.stdout.strip().splitlines() or [''])[-1]
        if r.returncode != 0 and truth:
            problems.append(f'independent check: {r.stdout.strip()[-400:]}')
    res = dict(case=name, fault=what if isinstance(what, str) else f'{len(what)} ground commands',
               injected_t_s=t_s, detected_after_s=detected_after, response=exp['response'],
               properties_ok=bool(summary.get('properties_ok')), rejoined=summary.get('rejoin_time_s'),
               gaps=summary.get('cycles', {}).get('gaps'), misses=summary.get('deadline_misses'),
               checker=chk, wall_s=round(wall, 1), ok=not problems, problems=problems, dir=out)
    if not keep and not problems:
        shutil.rmtree(work, ignore_errors=True)
    return res


def main():
    a = sys.argv[1:]
    if not a or a[0] in ('-h', '--help'):
        print(__doc__)
        return 2
    if a[0] == '--list':
        print('\n'.join(CASES))
        return 0
    if a[0] == '--list-ci':
        print('\n'.join(CI))
        return 0
    speed = float(a[a.index('--speed') + 1]) if '--speed' in a else 20.0
    binary = a[a.index('--bin') + 1] if '--bin' in a else os.path.join(ROOT, 'target', 'release', 'cmt')
    keep = a[a.index('--keep') + 1] if '--keep' in a else None
    name = a[0]
    if name not in CASES:
        print(f'unknown case {name}; --list shows them', file=sys.stderr)
        return 2
    r = run_case(name, speed, binary, keep)
    print(json.dumps(r))
    return 0 if r['ok'] else 1


if __name__ == '__main__':
    sys.exit(main())
