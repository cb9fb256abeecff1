#!/usr/bin/env bash
# The BAM table (docs/results/bam-sts3032/README.md): for every load and gain, the base model and the workbench's loop,
# estimated on sin_sin and validated on up_and_down of the same load and gain.
# Run from the repository root after `cargo build -p rig-cli`; prints the Markdown table and
# writes every run's steps (change, error, verdict) to $STEPS.
set -euo pipefail
B=${B:-assets/data/bam-sts3032/csv}; R=${R:-${CARGO_TARGET_DIR:-target}/debug/rig}
STEPS=${STEPS:-docs/results/bam-sts3032/steps.md}
{
  echo "# The workbench's loop on every BAM run, step by step"
  echo
  echo "Written by \`docs/results/bam-sts3032/table.sh\`. Each run: estimated on \`sin_sin\`, validated"
  echo "on \`up_and_down\` of the same load and gain. Every step is one change the loop made (+ added,"
  echo "− taken out, a → b replaced by the simpler b), the roll validation error after it, and the"
  echo "verdict of the diagnosis run on that step's model (– where the loop stopped without one)."
} > "$STEPS"
echo "| load | kp | base (deg) | after the loop (deg) | ratio | changes | loop kp (1/s²) | gravity g, p | ends on |"
echo "|---|---|---|---|---|---|---|---|---|"
for m in 0.259 0.3247 0.457; do for l in 0.05 0.07 0.1; do for kp in 4 8 16 32; do
  load="m${m}_l${l}"
  D="--data $B/${load}_kp${kp}_sin_sin.csv --validate $B/${load}_kp${kp}_up_and_down.csv"
  $R calibrate loop $D --json | STEPS="$STEPS" python3 -c "
import json,sys,math,os,re
d=json.load(sys.stdin); s=d['steps']; e=d['model']['roll']['effects']
base=s[0]['validation']['rmse']['roll']; after=s[-1]['validation']['rmse']['roll']
def change(x):
    a=x['added'].split(':')[0] if x['added'] else None
    r=x['removed'].split(':')[0] if x.get('removed') else None
    if a and r: return r+' → '+a
    if r: return '−'+r
    if a: return '+'+a+(' (with '+', '.join(x['with'])+')' if x['with'] else '')
    return 'refitted as given'
changes=', '.join(change(x) for x in s[1:]) or 'nothing'
kp=e.get('position_loop',{}).get('kp'); g=e.get('gravity')
deg=180/math.pi
def verdict(x, long=False):
    v=x.get('verdict',{}).get('roll')
    if not (v and v['rmse'] is not None and v['noise_floor']): return '–'
    out='%s (%.0f× the noise floor)'%(v['state'],v['rmse']/v['noise_floor'])
    m=re.search(r'lines up with the (.+?) \(', v['text'])
    if m: out+='; the force error lines up with the '+m.group(1)
    g=v.get('gave_way')
    if g: out+='; the drive gave way at %.2f s (%.2f rad off its goal after)'%(g['start_s'],g['gap_after'])
    return out
print('| m %s kg, l %s m | %s | %.2f | %.2f | %.2f | %s | %s | %s | %s |'%('$m','$l','$kp',base*deg,after*deg,after/base,changes,'%.0f'%kp if kp else '–','%.1f, %.3f'%(g['g'],g['p']) if g else '–',verdict(s[-1])))
with open(os.environ['STEPS'],'a') as f:
    f.write('\n## m %s kg, l %s m, kp %s\n\n| step | change | roll error (deg) | verdict on that model |\n|---|---|---|---|\n'%('$m','$l','$kp'))
    for i,x in enumerate(s):
        f.write('| %d | %s | %.3f | %s |\n'%(i,change(x),x['validation']['rmse']['roll']*deg,verdict(x)))
"
done; done; done
