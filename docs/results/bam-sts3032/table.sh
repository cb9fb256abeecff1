#!/usr/bin/env bash
# The README's BAM table: for every load and gain, the base model and the workbench's loop,
# estimated on sin_sin and validated on up_and_down of the same load and gain.
# Run from the repository root after `cargo build -p rig-cli`; prints the Markdown table.
set -euo pipefail
B=${B:-../shared/data/bam-sts3032/csv}; R=${R:-${CARGO_TARGET_DIR:-target}/debug/rig}
echo "| load | kp | base (deg) | after the loop (deg) | ratio | added | loop kp (1/s²) | gravity g, p | ends on |"
echo "|---|---|---|---|---|---|---|---|---|"
for m in 0.259 0.3247 0.457; do for l in 0.05 0.07 0.1; do for kp in 4 8 16 32; do
  load="m${m}_l${l}"
  D="--data $B/${load}_kp${kp}_sin_sin.csv --validate $B/${load}_kp${kp}_up_and_down.csv"
  $R calibrate loop $D --json | python3 -c "
import json,sys,math
d=json.load(sys.stdin); s=d['steps']; e=d['model']['roll']['effects']
base=s[0]['validation']['rmse']['roll']; after=s[-1]['validation']['rmse']['roll']
added=', '.join(x['added'].split(':')[0]+(' (+'+', '.join(x['with'])+')' if x['with'] else '') for x in s[1:]) or 'nothing'
kp=e.get('position_loop',{}).get('kp'); g=e.get('gravity')
deg=180/math.pi
v=s[-1].get('verdict',{}).get('roll')
ends='%s (%.0f× the noise floor)'%(v['state'],v['rmse']/v['noise_floor']) if v and v['rmse'] is not None and v['noise_floor'] else '–'
print('| m %s kg, l %s m | %s | %.2f | %.2f | %.2f | %s | %s | %s | %s |'%('$m','$l','$kp',base*deg,after*deg,after/base,added,'%.0f'%kp if kp else '–','%.1f, %.3f'%(g['g'],g['p']) if g else '–',ends))
"
done; done; done
