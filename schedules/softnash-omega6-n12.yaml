# Counterbalanced schedule made by `softnash schedule`; softnash run reads a participant's row from it.
# Regenerate it (do not edit it) when the protocol changes: protocol_sha256 must match the protocol.
study: softnash-omega6
protocol_sha256: 283b5258f128db453d0c4f147f2703c9b6b2b7781de838f4dfbe74cba23b6fa9
design: williams
seed: 7
sequences: 8
modes: [CLASSIC, NASH_0, NASH_1, NASH_2, NASH_3, NASH_5, NASH_8, NONE]
generated_by: "softnash-study 0.1.0"
notes:
  - "12 participants with 8 williams sequences: 1 complete block of 8, 4 sequences (3, 4, 6, 8) used once more than the others; nearest balanced counts: 8 or 16 participants"
  - "positions unbalanced: how often a mode is at a given position ranges from 1 to 2 (e.g. at position 1: NASH_0 2 times, CLASSIC 1 time)"
  - "carryover unbalanced: of the 56 ordered pairs of modes, 28 adjacent 2 times, 28 adjacent 1 time"
participants:
  - id: P01
    sequence: 8
    trials:
      - {mode: NASH_1, seed: 314698335}
      - {mode: NONE, seed: 2045213952}
      - {mode: CLASSIC, seed: 2139598902}
      - {mode: NASH_8, seed: 1262479525}
      - {mode: NASH_2, seed: 928803898}
      - {mode: NASH_0, seed: 1168671327}
      - {mode: NASH_5, seed: 776058088}
      - {mode: NASH_3, seed: 391246715}
  - id: P02
    sequence: 3
    trials:
      - {mode: NASH_0, seed: 2106886074}
      - {mode: NASH_3, seed: 392876141}
      - {mode: NASH_8, seed: 134623335}
      - {mode: NASH_5, seed: 868714205}
      - {mode: NONE, seed: 2132081826}
      - {mode: NASH_2, seed: 893745490}
      - {mode: NASH_1, seed: 962234243}
      - {mode: CLASSIC, seed: 1064405211}
  - id: P03
    sequence: 6
    trials:
      - {mode: NASH_2, seed: 860860081}
      - {mode: CLASSIC, seed: 1060286997}
      - {mode: NASH_5, seed: 1202604031}
      - {mode: NASH_1, seed: 740140295}
      - {mode: NASH_3, seed: 1701141539}
      - {mode: NONE, seed: 163236237}
      - {mode: NASH_0, seed: 566557965}
      - {mode: NASH_8, seed: 492543217}
  - id: P04
    sequence: 4
    trials:
      - {mode: NASH_3, seed: 184840586}
      - {mode: NASH_5, seed: 1570960101}
      - {mode: NASH_0, seed: 1939357209}
      - {mode: NASH_2, seed: 1429472174}
      - {mode: NASH_8, seed: 153763132}
      - {mode: CLASSIC, seed: 34580056}
      - {mode: NONE, seed: 1584767756}
      - {mode: NASH_1, seed: 967238796}
  - id: P05
    sequence: 2
    trials:
      - {mode: NASH_8, seed: 1483824047}
      - {mode: NASH_0, seed: 1969524483}
      - {mode: NONE, seed: 1709632919}
      - {mode: NASH_3, seed: 1909030355}
      - {mode: NASH_1, seed: 585045625}
      - {mode: NASH_5, seed: 751129778}
      - {mode: CLASSIC, seed: 1166256874}
      - {mode: NASH_2, seed: 1035217182}
  - id: P06
    sequence: 1
    trials:
      - {mode: NONE, seed: 1938226152}
      - {mode: NASH_8, seed: 342165730}
      - {mode: NASH_1, seed: 1944054270}
      - {mode: NASH_0, seed: 983590714}
      - {mode: CLASSIC, seed: 1132985969}
      - {mode: NASH_3, seed: 1965574591}
      - {mode: NASH_2, seed: 656833727}
      - {mode: NASH_5, seed: 640393729}
  - id: P07
    sequence: 7
    trials:
      - {mode: CLASSIC, seed: 802866}
      - {mode: NASH_1, seed: 1295716252}
      - {mode: NASH_2, seed: 1648040746}
      - {mode: NONE, seed: 2035808461}
      - {mode: NASH_5, seed: 103431852}
      - {mode: NASH_8, seed: 728849350}
      - {mode: NASH_3, seed: 187054511}
      - {mode: NASH_0, seed: 181868797}
  - id: P08
    sequence: 5
    trials:
      - {mode: NASH_5, seed: 239975299}
      - {mode: NASH_2, seed: 785082892}
      - {mode: NASH_3, seed: 1507534746}
      - {mode: CLASSIC, seed: 1173756652}
      - {mode: NASH_0, seed: 1150932431}
      - {mode: NASH_1, seed: 2111870007}
      - {mode: NASH_8, seed: 1868834141}
      - {mode: NONE, seed: 279997722}
  - id: P09
    sequence: 8
    trials:
      - {mode: NASH_1, seed: 673239614}
      - {mode: NONE, seed: 899514234}
      - {mode: CLASSIC, seed: 406268422}
      - {mode: NASH_8, seed: 624624033}
      - {mode: NASH_2, seed: 1985586367}
      - {mode: NASH_0, seed: 481427781}
      - {mode: NASH_5, seed: 1707823330}
      - {mode: NASH_3, seed: 640541447}
  - id: P10
    sequence: 3
    trials:
      - {mode: NASH_0, seed: 14598512}
      - {mode: NASH_3, seed: 906369793}
      - {mode: NASH_8, seed: 2146223373}
      - {mode: NASH_5, seed: 403742218}
      - {mode: NONE, seed: 1962275267}
      - {mode: NASH_2, seed: 1871064465}
      - {mode: NASH_1, seed: 1100040392}
      - {mode: CLASSIC, seed: 1802969053}
  - id: P11
    sequence: 6
    trials:
      - {mode: NASH_2, seed: 1069079750}
      - {mode: CLASSIC, seed: 709736810}
      - {mode: NASH_5, seed: 1382109360}
      - {mode: NASH_1, seed: 1353685685}
      - {mode: NASH_3, seed: 990679498}
      - {mode: NONE, seed: 1944233429}
      - {mode: NASH_0, seed: 709868806}
      - {mode: NASH_8, seed: 230305552}
  - id: P12
    sequence: 4
    trials:
      - {mode: NASH_3, seed: 947547252}
      - {mode: NASH_5, seed: 1958453756}
      - {mode: NASH_0, seed: 82904304}
      - {mode: NASH_2, seed: 1269430323}
      - {mode: NASH_8, seed: 326420706}
      - {mode: CLASSIC, seed: 276744745}
      - {mode: NONE, seed: 1396405442}
      - {mode: NASH_1, seed: 1498007395}
