import json, sys
a=json.load(open(sys.argv[1])); b=json.load(open(sys.argv[2]))
def flat(x, p=''):
    if isinstance(x, dict):
        for k,v in x.items(): yield from flat(v, p+'.'+k)
    elif isinstance(x, list):
        for i,v in enumerate(x): yield from flat(v, p+'[%d]'%i)
    elif isinstance(x,(int,float)) and not isinstance(x,bool):
        yield p, float(x)
fa=dict(flat(a)); fb=dict(flat(b))
assert fa.keys()==fb.keys()
par=[k for k in fa if not k.startswith(('.covariance','.std','.stages'))]
rel=lambda k: abs(fa[k]-fb[k])/max(abs(fa[k]),1.0)
print("parameters: worst relative difference %.2e (%s)" % max((rel(k),k) for k in par))
cov=[k for k in fa if k.startswith('.covariance')]
import math
n=math.sqrt(sum(fa[k]**2 for k in cov)); d=math.sqrt(sum((fa[k]-fb[k])**2 for k in cov))
print("covariance: relative difference %.2e" % (d/n))
st=[k for k in fa if k.startswith(('.std','.stages'))]
print("std and stage figures: worst relative difference %.2e (%s)" % max((abs(fa[k]-fb[k])/max(abs(fa[k]),1e-300), k) for k in st))
