"""Coefficients of the logarithm's polynomial (src/simd/ln.rs, ATANH) and their error.

R(z) / z = sum_n 2 z^n / (2n + 3), z = s^2 in [0, 0.02944], is economised from its first 25
terms to degree 5, 6 and 7 by Chebyshev polynomials in exact rational arithmetic; each line
prints the degree, the worst error it adds to ln (relative, and in ulps) on 2001 points, and
the coefficients as doubles. The crate uses degree 7. Run: python3 docs/scripts/ln_coefficients.py
"""
from fractions import Fraction as F
import math
N=24
a=[F(2,2*n+3) for n in range(N+1)]  # P(z)=sum a_n z^n, R(z)=z P(z)
zmax=F(0.02944)  # s^2 max: s=(sqrt2-1)/(sqrt2+1)=0.171573, s^2=0.0294373
def poly_mul(p,q):
    r=[F(0)]*(len(p)+len(q)-1)
    for i,x in enumerate(p):
        for j,y in enumerate(q): r[i+j]+=x*y
    return r
# substitute z = zmax*(t+1)/2 -> polynomial in t
lin=[zmax/2, zmax/2]
pt=[F(0)]
powr=[F(1)]
for n in range(N+1):
    pt=[ (pt[i] if i<len(pt) else 0) + (a[n]*powr[i] if i<len(powr) else 0) for i in range(max(len(pt),len(powr)))]
    powr=poly_mul(powr,lin)
# chebyshev polynomials T_k in t
T=[[F(1)],[F(0),F(1)]]
for k in range(2,N+2):
    T.append([ (2*(T[k-1][i-1] if i>=1 else 0)) - (T[k-2][i] if i<len(T[k-2]) else 0) for i in range(k+1)])
# convert power basis in t to chebyshev: solve from top degree
c=[F(0)]*(len(pt))
rem=pt[:]
for k in range(len(pt)-1,-1,-1):
    lead=rem[k]/T[k][k] if k<len(rem) else 0
    c[k]=lead
    for i in range(k+1): rem[i]-=lead*T[k][i]
import sys
for D in (5,6,7):
    # truncate at degree D, back to power basis in t then z
    pt2=[F(0)]*(D+1)
    for k in range(D+1):
        for i in range(k+1): pt2[i]+=c[k]*T[k][i]
    # t = 2z/zmax - 1
    lin2=[F(-1), 2/zmax]
    pz=[F(0)]*(D+1); powr=[F(1)]
    for i in range(D+1):
        for j,x in enumerate(powr): pz[j]+=pt2[i]*x
        powr=poly_mul(powr,lin2)
    coeffs=[float(x) for x in pz]
    # error check: relative error of log result contributed: s*z*(P-Ptrue) / (2s) = z*(P-Ptrue)/2
    worst=0
    for i in range(2001):
        z=zmax*F(i,2000)
        ptrue=sum(a[n]*z**n for n in range(N+1))
        papprox=sum(F(cf)*z**j for j,cf in enumerate(coeffs))
        e=abs(float(z*(papprox-ptrue)/2))
        worst=max(worst,e)
    print(D, "worst rel err %.3e = %.4f ulp" % (worst, worst/2**-53), [repr(x) for x in coeffs])
