# The data authors' published model (BAM M1, m1.json values as quoted in the data's README),
# simulated in free run on every up_and_down run: roll RMSE in degrees, whole run / last 30 %.
# docs/engineer.md compares these with the twin's base model. Run from the
# repository root: python3 docs/results/bam-sts3032/bam_m1_free_run.py
import csv, math, sys
kt=0.493361113420458; R=4.091639039952612; arm=0.001013109857077197
fb=0.005396014620122246; fv=0.0015897121338153768; qoff=-0.12583519139736365; egr=0.9003093479218511
def load(f):
    t=[];g=[];q=[]
    for r in csv.DictReader(open(f)):
        t.append(float(r['t']));g.append(float(r['p_roll']));q.append(float(r['q_roll']))
    return t,g,q
def sim(f,m,l,kp,dt=0.001):
    t,g,q=load(f); J=m*l*l+arm; th=q[0]; w=0.0; out=[]
    n=len(t); per=t[1]-t[0]; sub=int(round(per/dt))
    for i in range(n):
        out.append(th)
        for s in range(sub):
            goal=g[i]
            duty=max(-0.97,min(0.97,kp*0.166*egr*(goal-th)))
            V=6.0*duty
            tm=kt/R*V-kt*kt/R*w
            tg=-m*9.80665*l*math.sin(th+qoff)
            tstop=J/dt*w+tm+tg
            budget=fb+fv*abs(w)
            tf=-math.copysign(min(abs(tstop),budget),tstop)
            a=(tm+tg+tf)/J
            w+=dt*a; th+=dt*w
    return out,q
def rmse(a,b,lo=0): 
    return math.sqrt(sum((x-y)**2 for x,y in zip(a[lo:],b[lo:]))/len(a[lo:]))
B=sys.argv[1] if len(sys.argv)>1 else 'assets/data/bam-sts3032/csv'
for m in ['0.259','0.3247','0.457']:
  for l in ['0.05','0.07','0.1']:
    row=[]
    for kp in [4,8,16,32]:
      f=f'{B}/m{m}_l{l}_kp{kp}_up_and_down.csv'
      s,q=sim(f,float(m),float(l),kp)
      n=len(q); row.append('%.2f/%.2f'%(rmse(s,q)*180/math.pi, rmse(s,q,int(0.7*n))*180/math.pi))
    print(m,l,row)
