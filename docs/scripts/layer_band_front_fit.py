#!/usr/bin/env python3
"""dA/dt vs P from `LAYER_FRONT=1 cargo bench -p shaker-sim --bench layer_band` output (the
JSON lines on stdout): 11-point running averages of A and P, central-difference dA/dt, fit
dA/dt = beta * P through the origin over 5 cm^2 < A < 70 % of the small plate (88.2 cm^2).
Usage: python3 docs/scripts/layer_band_front_fit.py bench_output.jsonl"""
import json,sys
# dA/dt vs P from layer_band front series (grid-cell region of moving beads; 2 mm cells)
for line in open(sys.argv[1]):
    d=json.loads(line)
    if 'front' not in d: continue
    fr=d['front']
    t=[x[0] for x in fr]; A=[x[1] for x in fr]; P=[x[2] for x in fr]
    # running average over 11 points, central differences
    def ra(v,k=5): return [sum(v[max(0,i-k):i+k+1])/len(v[max(0,i-k):i+k+1]) for i in range(len(v))]
    As=ra(A); Ps=ra(P)
    pts=[]
    for i in range(1,len(t)-1):
        dadt=(As[i+1]-As[i-1])/(t[i+1]-t[i-1])
        # use the growth phase: 20 cm2 < A < 70% of plate
        if As[i]>5 and As[i]<0.7*88.2: pts.append((Ps[i],dadt))
    if len(pts)<3: print(d['accel'],'few pts',len(pts)); continue
    # fit through origin: beta = sum(P*dA)/sum(P^2)
    sPP=sum(p*p for p,_ in pts); sPA=sum(p*a for p,a in pts)
    beta=sPA/sPP
    res=[a-beta*p for p,a in pts]; n=len(pts)
    import math
    err=math.sqrt(sum(r*r for r in res)/(n-1)/sPP)
    print(f"accel {d['accel']} outcome {d['outcome']} t_end {d['t_end']} npts {n} beta {beta:.4f} +- {err:.4f} cm/s  (P range {min(p for p,_ in pts):.1f}-{max(p for p,_ in pts):.1f} cm)")
